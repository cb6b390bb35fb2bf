"""setup.py of the driftlab Python client: what pyproject.toml cannot say statically.

- version: CMakeLists.txt's `project(driftlab VERSION X.Y.Z)` (one truth for the project).
- the generated stubs: driftlab_pb2.py, driftlab_pb2_grpc.py and google/rpc/*_pb2.py, copied
  into the built package as driftlab/_generated (where driftlab/_stubs.py finds them). They come
  from $DRIFTLAB_PY_STUBS, else the repository's build/python (`./driftlab build` writes them
  there; the CMake target driftlab_python_stubs).
- nothing is written into the source tree: setuptools' build and egg-info folders go to
  build/python-package (or a temporary folder when the repository has no build/).
"""
import os
import re
import shutil
import tempfile

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
STUB_FILES = ("driftlab_pb2.py", "driftlab_pb2_grpc.py",
              os.path.join("google", "rpc", "status_pb2.py"),
              os.path.join("google", "rpc", "error_details_pb2.py"))


def project_version() -> str:
    """The VERSION of CMakeLists.txt's project(driftlab ...)."""
    with open(os.path.join(ROOT, "CMakeLists.txt")) as f:
        m = re.search(r"project\(\s*driftlab\s+VERSION\s+([0-9][0-9.]*)", f.read())
    if not m:
        raise RuntimeError(f"no `project(driftlab VERSION ...)` in {ROOT}/CMakeLists.txt")
    return m.group(1)


def stubs_dir() -> str:
    """The folder of the generated stubs; raises with what to do when there is none."""
    for d in (os.environ.get("DRIFTLAB_PY_STUBS", ""), os.path.join(ROOT, "build", "python")):
        if d and all(os.path.isfile(os.path.join(d, f)) for f in STUB_FILES):
            return d
    raise RuntimeError("driftlab: the generated stubs (driftlab_pb2.py, ...) were not found in "
                       "$DRIFTLAB_PY_STUBS or build/python; run `./driftlab build` first (or "
                       "`cmake --build build --target driftlab_python_stubs`)")


class BuildPyWithStubs(build_py):
    """build_py, plus the generated stubs as driftlab/_generated."""

    def run(self):
        super().run()
        src = stubs_dir()
        dst = os.path.join(self.build_lib, "driftlab", "_generated")
        for f in STUB_FILES:
            os.makedirs(os.path.dirname(os.path.join(dst, f)), exist_ok=True)
            shutil.copyfile(os.path.join(src, f), os.path.join(dst, f))


def scratch_dir() -> str:
    """Where setuptools' build/ and egg-info go: outside the source tree."""
    if os.path.isdir(os.path.join(ROOT, "build")):
        d = os.path.join(ROOT, "build", "python-package")
    else:
        d = os.path.join(tempfile.gettempdir(), f"driftlab-python-package-{os.getuid()}")
    os.makedirs(d, exist_ok=True)
    return d


_scratch = scratch_dir()
setup(version=project_version(), cmdclass={"build_py": BuildPyWithStubs},
      options={"build": {"build_base": os.path.join(_scratch, "build")},
               "egg_info": {"egg_base": _scratch}})
