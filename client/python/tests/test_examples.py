"""The examples run against a real server; the scripted controller completes a lap."""
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
EXAMPLES = os.path.join(HERE, "..", "examples")


def run(server, name, *args):
    return subprocess.run([sys.executable, os.path.join(EXAMPLES, name), "--server",
                           server.target, *args], capture_output=True, text=True, timeout=120)


def test_random_rollout(server):
    r = run(server, "random_rollout.py", "--track", "straight")
    assert r.returncode == 0, r.stderr
    assert "return" in r.stdout


# senato, and the tracks the controller did not lap before issue 15 (about 1 s each): vendrell
# (3 m/s over the reference into the corner at 200 m, a spin, off at 233 m), handling_track,
# lemans_alainprost_karting, norisring, and hairpin-2, whose finish the env never counted (an end
# projection one rounding short of the track length; sim/path_test.cc).
@pytest.mark.parametrize("track", ["senato", "vendrell", "handling_track",
                                   "lemans_alainprost_karting", "norisring", "hairpin-2"])
def test_scripted_controller_laps(server, track):
    r = run(server, "scripted_lap.py", "--track", track)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.startswith("goal"), r.stdout
