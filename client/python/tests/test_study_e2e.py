"""A tiny study end to end through the real server: `driftctl study run` (two methods, one short
track, one seed, a small budget), then `driftctl study report`, whose table is checked against
what the server stores for each cell's laps and plan, and whose figures must be real PNG and SVG
files."""
import csv
import json
import os
import subprocess

from conftest import BIN_DIR

DRIFTCTL = os.path.join(BIN_DIR, "driftctl")


def ctl(server, *args):
    env = dict(os.environ, DRIFTLAB_SERVER=server.target)
    return subprocess.run([DRIFTCTL, *args], capture_output=True, text=True, env=env,
                          timeout=300)


def test_a_tiny_study_runs_and_reports(server, client, tmp_path):
    run = ctl(server, "study", "run", "--methods", "plan,mlt-tgrl", "--tracks", "hairpin",
              "--surfaces", "gravel", "--env-steps", "1500", "--eval-laps", "2",
              "--checkpoint-every", "5", "--name", "tiny", "--request-id", "tiny-e2e")
    assert run.returncode == 0, run.stdout + run.stderr
    # One line per cell as it changes, then the study's line.
    assert "plan hairpin gravel: succeeded  1/1 laps, best" in run.stdout, run.stdout
    assert "mlt-tgrl hairpin gravel seed 1: training (jobs/" in run.stdout, run.stdout
    assert "mlt-tgrl hairpin gravel seed 1: succeeded  " in run.stdout, run.stdout
    last = run.stdout.strip().splitlines()[-1]
    assert last.endswith("succeeded  2/2 cells done  experiments/study-" +
                         last.split("/")[1].split()[0] + "  tiny"), last
    name = last.split()[0]

    # The same request id returns the same study, finished: nothing runs again.
    again = ctl(server, "--json", "study", "run", "--methods", "plan,mlt-tgrl", "--tracks",
                "hairpin", "--surfaces", "gravel", "--env-steps", "1500", "--eval-laps", "2",
                "--checkpoint-every", "5", "--name", "tiny", "--request-id", "tiny-e2e",
                "--detach")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["name"] == name

    study = client.get_study(name)
    plan_cell, trained = study.cells
    assert trained.env_steps == 1500
    assert len(trained.laps) == 2
    shown = ctl(server, "study", "show", name)
    assert shown.returncode == 0 and "reference hairpin surfaces/gravel: plans/" in shown.stdout

    out = tmp_path / "report"
    rep = ctl(server, "study", "report", name, "--out", str(out))
    assert rep.returncode == 0, rep.stdout + rep.stderr
    with open(out / "table.csv") as f:
        rows = {r["method"]: r for r in csv.DictReader(f)}
    assert set(rows) == {"plan", "mlt-tgrl"}
    # The plan row is the stored plan's own lap; the trained row the laps its evaluation stored.
    plan = client.get_plan(plan_cell.plan)
    assert abs(float(rows["plan"]["lap_time_avg_s_mean"]) - plan.lap_time_s) < 1e-6  # CSV: 10 digits
    laps = [client.get_lap(lap) for lap in trained.laps]
    done = [lap for lap in laps if lap.completed]
    assert float(rows["mlt-tgrl"]["completion_rate_mean"]) == len(done) / len(laps)
    assert abs(float(rows["mlt-tgrl"]["sideslip_max_deg_mean"]) -
               max(lap.statistics.sideslip_max_deg for lap in laps)) < 1e-6
    assert int(float(rows["mlt-tgrl"]["env_steps_mean"])) == 1500
    # Lap progress: the share of the lap each evaluation lap drove, 1 for the plan's own lap.
    length = client.get_track("hairpin").length_m
    shares = [1.0 if lap.completed else min(1.0, float(lap.trace["progress_m"].max()) / length)
              for lap in laps]
    assert abs(float(rows["mlt-tgrl"]["progress_mean"]) - sum(shares) / len(shares)) < 1e-6
    assert float(rows["plan"]["progress_mean"]) == 1.0
    table = (out / "table.md").read_text()
    assert "| plan |" in table and "| mlt-tgrl |" in table, table
    with open(out / "cells.csv") as f:
        cells = list(csv.DictReader(f))
    assert [(c["method"], c["state"]) for c in cells] == [("plan", "succeeded"),
                                                          ("mlt-tgrl", "succeeded")]
    for kind in ("plan", "laps", "ablation", "training"):
        png = out / "figures" / f"{kind}-hairpin-gravel.png"
        svg = out / "figures" / f"{kind}-hairpin-gravel.svg"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", png
        assert b"<svg" in svg.read_bytes()[:2000], svg

    # Evaluated again on a plant whose friction and mass vary by +-20 % per lap (driftctl), then
    # one method again (Python): the training is kept, the evaluation is new.
    ree = ctl(server, "study", "reevaluate", name, "--eval-randomisation", "0.2")
    assert ree.returncode == 0, ree.stdout + ree.stderr
    assert ree.stdout.startswith(name + "  running"), ree.stdout
    again = client.wait_study(name, timeout_s=120, poll_s=0.2)
    assert again.state == "succeeded"
    assert abs(again.spec.eval_randomisation - 0.2) < 1e-12
    plan_again, trained_again = again.cells
    assert plan_again.laps == plan_cell.laps  # The plan row is its own lap, not evaluated.
    assert trained_again.train_run == trained.train_run
    assert trained_again.env_steps == 1500
    assert len(trained_again.laps) == 2 and not set(trained_again.laps) & set(trained.laps)
    job = client.get_job(trained_again.jobs[-1])
    assert abs(job.spec.evaluate.randomisation - 0.2) < 1e-12
    once_more = client.reevaluate_study(name, methods="mlt-tgrl")
    assert once_more.state == "running"
    last = client.wait_study(name, timeout_s=120, poll_s=0.2)
    assert last.cells[1].train_run == trained.train_run
    assert not set(last.cells[1].laps) & set(trained_again.laps)
