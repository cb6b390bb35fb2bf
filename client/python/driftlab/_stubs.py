"""Finds the generated protobuf/gRPC modules (built by `./driftlab build` into build/python):
driftlab_pb2, driftlab_pb2_grpc and google.rpc.{status,error_details}_pb2 (a PEP 420 namespace
beside Debian's google.protobuf)."""
import importlib
import os
import sys

_here = os.path.dirname(os.path.abspath(__file__))
_candidates = [
    os.environ.get("DRIFTLAB_PY_STUBS", ""),
    # Installed: by pip (client/python/setup.py) or the Debian package (deploy/CMakeLists.txt).
    os.path.join(_here, "_generated"),
    os.path.join(_here, "..", "..", "..", "build", "python"),  # The source tree, after a build.
]
for _dir in _candidates:
    if _dir and os.path.isfile(os.path.join(_dir, "driftlab_pb2.py")):
        _dir = os.path.abspath(_dir)
        if _dir not in sys.path:
            sys.path.insert(0, _dir)
        break
else:
    raise ImportError(
        "driftlab: the generated Python stubs (driftlab_pb2.py) were not found; run "
        "`./driftlab build` (they go to build/python) or set DRIFTLAB_PY_STUBS to their folder")

pb = importlib.import_module("driftlab_pb2")
rpc = importlib.import_module("driftlab_pb2_grpc")
status_pb2 = importlib.import_module("google.rpc.status_pb2")
error_details_pb2 = importlib.import_module("google.rpc.error_details_pb2")
