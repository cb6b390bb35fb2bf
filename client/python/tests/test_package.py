"""`pip install ./client/python` with Debian's python3, pip, setuptools and wheel (no network:
--no-build-isolation), then the installed package alone against a real server."""
import os
import re
import subprocess
import sys
import textwrap

from conftest import ROOT

PACKAGE = os.path.join(ROOT, "client", "python")


def test_pip_install_target_then_client(server, tmp_path):
    target = str(tmp_path / "site")
    env = {k: v for k, v in os.environ.items() if k not in ("DRIFTLAB_PY_STUBS", "PYTHONPATH")}
    stubs = os.environ.get("DRIFTLAB_PY_STUBS")  # The build's stubs (ctest), else build/python.
    pip_env = dict(env, **({"DRIFTLAB_PY_STUBS": stubs} if stubs else {}))
    pip = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "--no-build-isolation",
         "--no-index", "--quiet", "--target", target, PACKAGE],
        env=pip_env, capture_output=True, text=True, timeout=120)
    assert pip.returncode == 0, pip.stdout + pip.stderr
    with open(os.path.join(ROOT, "CMakeLists.txt")) as f:
        version = re.search(r"project\(driftlab VERSION ([0-9.]+)", f.read()).group(1)
    # -I: no PYTHONPATH, user site or working directory; sys.path is the interpreter's and target.
    check = textwrap.dedent(f"""
        import importlib.metadata, os, sys
        sys.path.insert(0, {target!r})
        import driftlab, driftlab._stubs
        assert driftlab.__file__.startswith({target!r}), driftlab.__file__
        assert driftlab._stubs.pb.__file__.startswith(
            os.path.join({target!r}, "driftlab", "_generated")), driftlab._stubs.pb.__file__
        assert os.path.isfile(os.path.join({target!r}, "driftlab", "py.typed"))
        dist = importlib.metadata.distribution("driftlab")
        assert dist.version == {version!r}, dist.version
        with driftlab.Client({server.target!r}) as c:
            names = [s.name for s in c.list_surfaces()]
            assert "surfaces/tarmac" in names, names
        print("ok", dist.version)
    """)
    run = subprocess.run([sys.executable, "-I", "-c", check], env=env, cwd=str(tmp_path),
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.strip() == f"ok {version}"
    assert not os.path.exists(os.path.join(PACKAGE, "build"))  # Nothing in the source tree.
    assert not any(n.endswith(".egg-info") for n in os.listdir(PACKAGE))
