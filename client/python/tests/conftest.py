"""Starts a real driftlabd server on a free loopback port with a fresh SQLite file.

Fixtures: `server` (.target "127.0.0.1:PORT", .db, .log_path), `client` (a driftlab.Client) and
`senato_plan` (the final Job of a plan of senato at 2 m). DRIFTLAB_BIN_DIR picks the folder
with driftlabd and driftctl (default build/bin); DRIFTLAB_PY_STUBS the generated stubs (default
build/python).
"""
import os
import re
import subprocess
import sys
import tempfile
import time

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.join(ROOT, "client", "python"))
BIN_DIR = os.environ.get("DRIFTLAB_BIN_DIR", os.path.join(ROOT, "build", "bin"))


class Server:
    """driftlabd serve on 127.0.0.1:0 with its db and log in `tmp`; extra_args go to serve
    (--tls-cert ..., --auth-tokens ...)."""

    def __init__(self, tmp, extra_args=(), name="py"):
        self.db = os.path.join(tmp, f"{name}.db")
        self.log_path = os.path.join(tmp, f"{name}-server.log")
        self.log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [os.path.join(BIN_DIR, "driftlabd"), "serve", "--listen", "127.0.0.1:0", "--db",
             self.db, "--workers", "1", *extra_args], stderr=self.log,
            stdout=subprocess.DEVNULL)
        self.target = None
        deadline = time.monotonic() + 30
        while self.target is None and time.monotonic() < deadline:
            time.sleep(0.05)
            with open(self.log_path) as f:
                m = re.search(r"serving on (127\.0\.0\.1:\d+)", f.read())
            if m:
                self.target = m.group(1)
            if self.proc.poll() is not None:
                break
        if self.target is None:
            with open(self.log_path) as f:
                raise RuntimeError("driftlabd did not start:\n" + f.read())

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=30)
        self.log.close()


@pytest.fixture(scope="session")
def server():
    with tempfile.TemporaryDirectory() as tmp:
        s = Server(tmp)
        yield s
        s.stop()
        assert s.proc.returncode == 0


@pytest.fixture(scope="session")
def client(server):
    from driftlab import Client
    with Client(server.target) as c:
        yield c


@pytest.fixture(scope="session")
def senato_plan(client):
    """The final Job of a converged plan of senato at 2 m, shared by the tests (~1 s)."""
    job = client.submit_plan(track="senato", ds_m=2.0, boundary_margin_m=0.5)
    return client.wait(job, timeout_s=120)
