"""The examples run against a real server; the scripted controller completes a lap."""
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLES = os.path.join(HERE, "..", "examples")


def run(server, name, *args):
    return subprocess.run([sys.executable, os.path.join(EXAMPLES, name), "--server",
                           server.target, *args], capture_output=True, text=True, timeout=120)


def test_random_rollout(server):
    r = run(server, "random_rollout.py", "--track", "straight")
    assert r.returncode == 0, r.stderr
    assert "return" in r.stdout


def test_scripted_controller_laps_senato(server):
    r = run(server, "scripted_lap.py", "--track", "senato")
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("goal")
