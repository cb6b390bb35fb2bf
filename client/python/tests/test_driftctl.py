"""driftctl (client/cli) end to end against the real server, including its exit codes."""
import json
import os
import subprocess

from conftest import BIN_DIR

DRIFTCTL = os.path.join(BIN_DIR, "driftctl")


def ctl(server, *args, stdin=None, server_target=None):
    env = dict(os.environ, DRIFTLAB_SERVER=server_target or server.target)
    return subprocess.run([DRIFTCTL, *args], input=stdin, capture_output=True, text=True,
                          env=env, timeout=180)


def test_plan_waits_and_prints_json(server):
    r = ctl(server, "--json", "plan", "--track", "straight", "--ds", "2")
    assert r.returncode == 0, r.stderr
    job = json.loads(r.stdout)
    assert job["state"] == "JOB_STATE_SUCCEEDED" and int(job["plan_id"]) > 0
    r = ctl(server, "jobs", "show", job["id"])
    assert r.returncode == 0 and "succeeded" in r.stdout
    r = ctl(server, "--json", "laps", "list", "--track", "straight", "--method", "mlt-plan")
    laps = [json.loads(line) for line in r.stdout.splitlines()]
    assert any(int(l["id"]) in [int(i) for i in job["lap_ids"]] for l in laps)
    lap_id = job["lap_ids"][0]
    r = ctl(server, "laps", "export", str(lap_id))
    rows = r.stdout.splitlines()
    assert rows[0].startswith("s_m,x_m,y_m") and len(rows) > 10


def test_detach_watch_and_cancel(server):
    r = ctl(server, "train", "--preset", "cl-rl", "--track", "straight", "--episodes", "100000",
            "--detach")
    assert r.returncode == 0, r.stderr
    job_id = r.stdout.strip()
    assert job_id.startswith("job-")
    r = ctl(server, "jobs", "cancel", job_id)
    assert r.returncode == 0, r.stderr
    # Watching a cancelled job: exit code 3.
    r = ctl(server, "jobs", "watch", job_id)
    assert r.returncode == 3
    assert "cancelled" in r.stdout
    r = ctl(server, "jobs", "cancel", job_id)
    assert r.returncode == 1 and "FAILED_PRECONDITION" in r.stderr
    r = ctl(server, "runs", "list", "--kind", "train")
    assert r.returncode == 0 and "cl-rl" in r.stdout


def test_exit_codes_on_errors(server):
    r = ctl(server, "plan", "--track", "atlantis")
    assert r.returncode == 1 and "NOT_FOUND" in r.stderr and "track.name" in r.stderr
    r = ctl(server, "plan")
    assert r.returncode == 2 and "--track is required" in r.stderr
    r = ctl(server, "plan", "--track", "senato", "--bogus", "1")
    assert r.returncode == 2 and "--bogus" in r.stderr
    r = ctl(server, "frobnicate")
    assert r.returncode == 2
    r = ctl(server, "info", server_target="127.0.0.1:1")
    assert r.returncode == 4 and "UNAVAILABLE" in r.stderr
    r = ctl(server, "jobs", "show", "job-99999")
    assert r.returncode == 1 and "NOT_FOUND" in r.stderr


def test_sim_from_stdin(server):
    r = ctl(server, "sim", "--track", "straight", "--envs", "2",
            stdin="0 0.7 0 0.7\n0.1 0.8 0 0.6\nreset\n0 0.7 0 0.7\n")
    assert r.returncode == 0, r.stderr
    lines = [json.loads(l) for l in r.stdout.splitlines()]
    assert len(lines[0]["observation_spec"]["low"]) == 38  # The session.
    assert len(lines[1]["observations"]) == 2 * 38            # The reset.
    steps = [l for l in lines if "rewards" in l]
    assert len(steps) == 3 and all(len(s["rewards"]) == 2 for s in steps)
    r = ctl(server, "sim", "--track", "straight", stdin="0 5\n")
    assert r.returncode == 1 and "actions[1]" in r.stderr
    r = ctl(server, "sim", "--track", "straight", stdin="zero one\n")
    assert r.returncode == 2


def test_tracks_and_info(server):
    r = ctl(server, "tracks")
    assert r.returncode == 0 and "senato" in r.stdout
    r = ctl(server, "--json", "info")
    assert json.loads(r.stdout)["version"]
