"""driftlab.report and the client's study methods: (a) the tables from hand-built cells against
hand-computed means and sample standard deviations; (b) the figures from hand-built arrays; (c)
Client.create_study ... wait_study and the whole report (python3 -m driftlab.report) against a
stand-in of the server's services in this process (a constructed study, its plan, laps, track
and metrics); no driftlabd needed."""
import csv
import io
import math
import os
import subprocess
import sys
import threading
from concurrent import futures

import grpc
import numpy as np
import pytest

from conftest import ROOT

from driftlab import Client, NotFound, Study, StudyCell
from driftlab import report as R
from driftlab._stubs import pb, rpc

PACKAGE = os.path.join(ROOT, "client", "python")


# ----- (a) the tables ---------------------------------------------------------------------------

def stats(completion, lap_min, lap_avg, beta_max, beta_avg=None, laps=10, **more):
    """A LapStatistics dict; lap_min/lap_avg None: no lap completed."""
    completed = int(round(completion * laps))
    out = {k: 0.0 for k in R.RAW_STATISTIC_KEYS}
    out.update(laps=laps, completed_laps=completed, completion_rate=completion,
               lap_time_min_s=lap_min or 0.0, lap_time_avg_s=lap_avg or 0.0,
               sideslip_max_deg=beta_max,
               sideslip_avg_of_lap_max_deg=beta_max - 2 if beta_avg is None else beta_avg)
    out.update(more)
    return out


def cell(method, seed, st=None, state="succeeded", track="ring", surface="tarmac", **more):
    rec = {"method": method, "track": track, "surface": surface, "seed": seed, "state": state,
           "statistics": st, "train_run": f"runs/{100 + seed}" if method not in
           ("plan", "classical", "nmpc", "my-method") else ""}
    rec.update(more)
    return rec


def hand_built_cells():
    """Cells in an order unlike the table's: classical and a method the table does not know come
    first, then mlt-tgrl (3 seeds), plan, cl-rl (no lap; seed 3 failed), mlt-rl (one seed
    without a lap), and a second surface."""
    return [
        cell("classical", 0, stats(1.0, 60.0, 61.0, 3.0)),
        cell("my-method", 0, stats(0.5, 50.0, 52.0, 10.0)),
        cell("mlt-tgrl", 1, stats(1.0, 39.0, 40.0, 20.0, offset_avg_m=0.1),
             env_steps=1000, train_time_s=10.0),
        cell("mlt-tgrl", 2, stats(0.9, 41.0, 42.0, 22.0, offset_avg_m=-0.2),
             env_steps=1000, train_time_s=12.0),
        cell("mlt-tgrl", 3, stats(0.8, 45.0, 47.0, 24.0, offset_avg_m=0.4),
             env_steps=1000, train_time_s=17.0),
        cell("plan", 0, stats(1.0, 33.1, 33.1, 29.9, laps=1), plan="plans/1"),
        cell("cl-rl", 1, stats(0.0, None, None, 5.0)),
        cell("cl-rl", 2, stats(0.0, None, None, 7.0)),
        cell("cl-rl", 3, None, state="failed", error="train job jobs/9 failed: out of memory"),
        cell("mlt-rl", 1, stats(0.5, 44.0, 45.0, 18.0)),
        cell("mlt-rl", 2, stats(0.0, None, None, 16.0)),
        cell("mlt-tgrl", 1, stats(1.0, 50.0, 51.0, 12.0), surface="gravel"),
    ]


def rows_by(rows, method, surface="tarmac"):
    (row,) = [r for r in rows if r["method"] == method and r["surface"] == surface]
    return row


def test_summary_means_and_sample_standard_deviations_by_hand():
    rows = R.summarise_cells(hand_built_cells())
    r = rows_by(rows, "mlt-tgrl")
    assert (r["seeds"], r["cells"], r["n"]) == ([1, 2, 3], 3, 3)
    # Lap time avg 40, 42, 47: mean 43, deviations -3, -1, 4 -> sd sqrt(26 / 2) = sqrt(13).
    assert r["lap_time_avg_s"]["mean"] == pytest.approx(43.0)
    assert r["lap_time_avg_s"]["sd"] == pytest.approx(math.sqrt(13.0))
    assert r["lap_time_min_s"]["mean"] == pytest.approx(125.0 / 3)
    # Sideslip max 20, 22, 24: mean 22, sd 2; completion 1, 0.9, 0.8: mean 0.9, sd 0.1.
    assert (r["sideslip_max_deg"]["mean"], r["sideslip_max_deg"]["sd"]) == pytest.approx((22, 2))
    assert (r["completion_rate"]["mean"], r["completion_rate"]["sd"]) == pytest.approx((0.9, 0.1))
    # Signed offsets 0.1, -0.2, 0.4: mean 0.1, sd sqrt((0 + 0.09 + 0.09) / 2) = 0.3.
    assert r["offset_avg_m"]["mean"] == pytest.approx(0.1)
    assert r["offset_avg_m"]["sd"] == pytest.approx(0.3)
    # Training per cell: 10, 12, 17 s: mean 13, sd sqrt((9 + 1 + 16) / 2) = sqrt(13).
    assert r["train_time_s"]["mean"] == pytest.approx(13.0)
    assert r["train_time_s"]["sd"] == pytest.approx(math.sqrt(13.0))
    assert (r["env_steps"]["mean"], r["env_steps"]["sd"]) == (1000.0, 0.0)
    assert r["trained"]

    # One seed: its value, no spread.
    p = rows_by(rows, "plan")
    assert (p["lap_time_min_s"]["mean"], p["lap_time_min_s"]["sd"]) == (33.1, None)
    assert not p["trained"]

    # No lap completed: no lap time; the failed seed is not counted, completion over the rest.
    c = rows_by(rows, "cl-rl")
    assert (c["cells"], c["n"], c["states"]) == (3, 2, {"succeeded": 2, "failed": 1})
    assert c["lap_time_min_s"] == {"mean": None, "sd": None, "n": 0}
    assert c["lap_time_avg_s"]["mean"] is None
    assert c["completion_rate"]["mean"] == 0.0 and c["completion_rate"]["sd"] == 0.0
    assert (c["sideslip_max_deg"]["mean"], c["sideslip_max_deg"]["sd"]) == pytest.approx(
        (6.0, math.sqrt(2.0)))

    # Lap times over the seeds with a completed lap only; completion over both.
    m = rows_by(rows, "mlt-rl")
    assert m["lap_time_avg_s"] == {"mean": 45.0, "sd": None, "n": 1}
    assert m["completion_rate"]["mean"] == pytest.approx(0.25) and m["n"] == 2


def test_summary_orders_tracks_surfaces_then_the_fixed_method_order():
    cells = hand_built_cells() + [cell("plan", 0, stats(1.0, 70.0, 70.0, 25.0), track="oval")]
    rows = R.summarise_cells(cells)
    assert [(r["track"], r["surface"], r["method"]) for r in rows] == [
        ("ring", "tarmac", "plan"), ("ring", "tarmac", "mlt-tgrl"), ("ring", "tarmac", "mlt-rl"),
        ("ring", "tarmac", "cl-rl"), ("ring", "tarmac", "classical"),
        ("ring", "tarmac", "my-method"), ("ring", "gravel", "mlt-tgrl"),
        ("oval", "tarmac", "plan")]


def test_markdown_and_csv_tables():
    cells = hand_built_cells()
    rows = R.summarise_cells(cells)
    md = R.markdown_report(rows, "study")
    assert "sample standard deviation" in md and "n − 1" in md
    lines = {}  # The first table's lines (ring, tarmac), by method.
    for line in md.splitlines():
        if line.startswith("| ") and "---" not in line:
            lines.setdefault(line.split(" | ")[0].strip("| "), line)
    tgrl = [c.strip() for c in lines["mlt-tgrl"].strip("|").split("|")]
    # method, seeds, n, completion, lap min, lap avg, sideslip max, ...
    assert tgrl[:7] == ["mlt-tgrl", "1–3", "3 of 3", "0.90 ± 0.10", "41.67 ± 3.06",
                        "43.00 ± 3.61", "22.0 ± 2.0"]
    assert tgrl[-2:] == ["1,000 ± 0", "13.0 ± 3.6"]
    clrl = [c.strip() for c in lines["cl-rl"].strip("|").split("|")]
    assert clrl[2:6] == ["2 of 3", "0.00 ± 0.00", "—", "—"]
    mlt_rl = [c.strip() for c in lines["mlt-rl"].strip("|").split("|")]
    assert mlt_rl[4:6] == ["44.00 (1)", "45.00 (1)"]  # One of the two seeds had a lap.
    plan = [c.strip() for c in lines["plan"].strip("|").split("|")]
    assert plan[4:6] == ["33.10", "33.10"] and plan[-2:] == ["—", "—"]

    table = list(csv.DictReader(io.StringIO(R.summary_csv(rows))))
    assert [t["method"] for t in table[:6]] == ["plan", "mlt-tgrl", "mlt-rl", "cl-rl",
                                                "classical", "my-method"]
    t = table[1]
    assert float(t["lap_time_avg_s_mean"]) == pytest.approx(43.0)
    assert float(t["lap_time_avg_s_sd"]) == pytest.approx(math.sqrt(13.0), rel=1e-9)
    assert (t["seeds"], t["cells"], t["n"], t["lap_time_n"]) == ("1 2 3", "3", "3", "3")
    c = table[3]
    assert c["lap_time_min_s_mean"] == c["lap_time_avg_s_mean"] == c["lap_time_min_s_sd"] == ""
    assert float(c["completion_rate_mean"]) == 0.0 and c["lap_time_n"] == "0"
    assert table[0]["lap_time_min_s_sd"] == ""  # One seed: no spread.


def test_ablation_table_has_the_ablation_methods_in_order():
    cells = hand_built_cells() + [
        cell("mlt-tgrl-no-aas", 1, stats(1.0, 42.0, 44.0, 19.0)),
        cell("cl-tgrl", 1, stats(1.0, 48.0, 49.0, 12.0))]
    ab = R.ablation_rows(R.summarise_cells(cells))
    assert [(a["method"], a["reference"], a["controller"], a["variant"], a["surface"])
            for a in ab] == [
        ("mlt-tgrl", "MLT", "TgRL", "", "tarmac"), ("mlt-rl", "MLT", "RL", "", "tarmac"),
        ("cl-tgrl", "CL", "TgRL", "", "tarmac"), ("cl-rl", "CL", "RL", "", "tarmac"),
        ("mlt-tgrl-no-aas", "MLT", "TgRL", "no AAS", "tarmac"),
        ("mlt-tgrl", "MLT", "TgRL", "", "gravel")]
    md = R.markdown_report(R.summarise_cells(cells))
    ablation = md.split("# Ablation", 1)[1]
    assert "| mlt-tgrl | MLT | TgRL | — | 3 of 3 | 43.00 ± 3.61 | 22.0 ± 2.0 | 0.10 ± 0.30 |" \
           " 0.90 ± 0.10 |" in ablation
    assert "| cl-rl | CL | RL | — | 2 of 3 | — |" in ablation
    assert "classical" not in ablation and "| plan |" not in ablation
    csv_rows = list(csv.DictReader(io.StringIO(
        R.summary_csv(ab, extra=("reference", "controller", "variant")))))
    assert csv_rows[4]["variant"] == "no AAS"
    assert "none of the ablation's methods" in R.markdown_report(
        R.summarise_cells([cell("plan", 0, stats(1.0, 1.0, 1.0, 1.0))]))


def test_cells_csv_has_every_cell_raw():
    cells = hand_built_cells()
    table = list(csv.DictReader(io.StringIO(R.cells_csv(cells))))
    assert len(table) == len(cells)
    assert [t["method"] for t in table] == [c["method"] for c in cells]
    failed = table[8]
    assert (failed["state"], failed["seed"], failed["laps"], failed["completion_rate"]) == (
        "failed", "3", "", "")
    assert failed["error"] == "train job jobs/9 failed: out of memory"
    no_lap = table[6]
    assert no_lap["lap_time_min_s"] == "" and no_lap["completed_laps"] == "0"
    assert no_lap["sideslip_max_deg"] == "5"
    assert float(table[2]["lap_time_avg_s"]) == 40.0 and table[2]["train_run"] == "runs/101"


def test_cell_record_from_a_study_cell_message():
    msg = pb.StudyCell(method="mlt-tgrl", track="ring", surface="surfaces/gravel", seed=2,
                       state=pb.STUDY_CELL_STATE_SUCCEEDED, train_run="runs/5",
                       evaluate_run="runs/6", laps=["laps/1", "laps/2"], env_steps=500,
                       train_time_s=3.5, jobs=["jobs/1", "jobs/2"],
                       statistics=pb.LapStatistics(laps=2, completed_laps=1,
                                                   completion_rate=0.5, lap_time_min_s=40.0))
    for given in (msg, StudyCell(msg)):
        rec = R.cell_record(given)
        assert (rec["surface"], rec["state"], rec["seed"], rec["laps"]) == (
            "gravel", "succeeded", 2, ["laps/1", "laps/2"])
        assert rec["statistics"]["lap_time_min_s"] == 40.0 and rec["error"] == ""
    failed = R.cell_record(pb.StudyCell(method="cl-rl", state=pb.STUDY_CELL_STATE_FAILED,
                                        error={"code": 13, "message": "boom"}))
    assert (failed["statistics"], failed["error"], failed["surface"]) == (None, "boom", "tarmac")


# ----- (b) the figures --------------------------------------------------------------------------

def ring(n=241, radius=40.0):
    s = np.linspace(0.0, 2 * np.pi * radius, n)
    th = s / radius
    beta = np.radians(25.0) * np.sin(3 * th)  # Crosses +-15 deg six times a lap.
    nodes = {"s_m": s, "x_m": radius * np.cos(th), "y_m": radius * np.sin(th),
             "yaw_rad": th + np.pi / 2 + beta, "speed_mps": 12 + 4 * np.cos(3 * th),
             "sideslip_rad": beta, "steer_rad": 0.1 + 0 * s, "slip_ratio": 0.05 * np.sin(th),
             "time_s": s / 12}
    centreline = {"s_m": s, "x_m": nodes["x_m"], "y_m": nodes["y_m"],
                  "heading_rad": th + np.pi / 2, "width_left_m": 3 + 0 * s,
                  "width_right_m": 4 + 0 * s}
    return nodes, centreline


def assert_images(paths):
    assert [os.path.splitext(p)[1] for p in paths] == [".png", ".svg"]
    with open(paths[0], "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert os.path.getsize(paths[0]) > 5000
    with open(paths[1]) as f:
        assert "<svg" in f.read()


def test_cars_are_drawn_exactly_where_the_sideslip_exceeds_15_degrees(tmp_path):
    nodes, centreline = ring()
    drifting = np.flatnonzero(np.abs(np.degrees(nodes["sideslip_rad"])) > 15.0)
    assert 0 < len(drifting) < len(nodes["s_m"])
    fig = R.plan_figure(nodes, centreline, title="ring")
    ax = fig.axes[0]
    cars = [p for p in ax.patches if p.get_gid() == "car"]
    assert len(cars) == len(drifting)
    centres = np.array([p.get_xy()[:4].mean(axis=0) for p in cars])
    assert np.allclose(centres, np.column_stack([nodes["x_m"], nodes["y_m"]])[drifting])
    assert fig.axes[1].get_ylabel() == "speed (m/s)"  # The colour bar, with its unit.
    assert ax.get_aspect() == 1.0
    assert_images(R.save_figure(fig, str(tmp_path / "plan")))

    # With a spacing: a subset of the drifting nodes, at least that far apart along s.
    spaced = R.car_indices(nodes["s_m"], nodes["sideslip_rad"], spacing_m=10.0)
    assert set(spaced) <= set(drifting) and len(spaced) < len(drifting)
    assert np.all(np.diff(nodes["s_m"][spaced]) >= 10.0)
    fig = R.plan_figure(nodes, None, car_spacing_m=10.0)
    assert sum(p.get_gid() == "car" for p in fig.axes[0].patches) == len(spaced)


def test_car_corners_and_track_edges_by_hand():
    corners = R.car_corners(10.0, 5.0, np.pi / 2)  # Pointing along +y.
    assert np.allclose(corners.min(axis=0), [10 - 0.9, 5 - 2.2])
    assert np.allclose(corners.max(axis=0), [10 + 0.9, 5 + 2.2])
    assert np.allclose(corners[0], [10 - 0.9, 5 + 2.2])  # Front left.
    straight = {"x_m": np.array([0.0, 1.0]), "y_m": np.array([0.0, 0.0]),
                "heading_rad": np.zeros(2), "width_left_m": np.array([2.0, 2.0]),
                "width_right_m": np.array([3.0, 3.0])}
    left, right = R.track_edges(straight)
    assert np.allclose(left, [[0, 2], [1, 2]]) and np.allclose(right, [[0, -3], [1, -3]])


def test_stage_boundaries_and_moving_average_by_hand():
    episodes = np.arange(1, 7)
    stage = np.array([1, 1, 2, 2, 3, 3])
    env_steps = np.array([100, 200, 300, 400, 500, 600])
    # Stage 2 begins with episode 3: after episode 2's 200 env steps; stage 3 after 400.
    assert R.stage_boundaries(episodes, stage, episodes, env_steps) == [(200.0, 2), (400.0, 3)]
    assert R.stage_boundaries(episodes, np.full(6, 3), episodes, env_steps) == []
    assert np.allclose(R.moving_average(np.array([1.0, 3.0, 5.0, 7.0]), 2), [1, 2, 4, 6])


def test_laps_ablation_and_training_figures_write_png_and_svg(tmp_path):
    nodes, _ = ring()
    lap = {"s_m": nodes["s_m"], "speed_mps": nodes["speed_mps"] * 0.9,
           "sideslip_rad": nodes["sideslip_rad"] * 0.6, "steer_rad": nodes["steer_rad"],
           "throttle_action": np.cos(nodes["s_m"] / 40.0)}
    fig = R.laps_figure(nodes, lap, "mlt-tgrl seed 1 (40.0 s)", title="ring")
    labels = [line.get_label() for ax in fig.axes for line in ax.get_lines()]
    assert "MLT plan: slip ratio (no throttle in the plan)" in labels
    assert "mlt-tgrl seed 1 (40.0 s): throttle action" in labels
    assert_images(R.save_figure(fig, str(tmp_path / "laps")))
    assert_images(R.save_figure(R.laps_figure(nodes, None), str(tmp_path / "laps-plan-only")))

    rows = [r for r in R.summarise_cells(hand_built_cells()) if r["surface"] == "tarmac"]
    fig = R.ablation_figure(rows, title="ring, tarmac")
    no_lap = [p for p in fig.axes[0].patches if p.get_gid() == "no-lap"]
    assert len(no_lap) == 1  # cl-rl: the only method without a completed lap.
    assert [t.get_text() for t in fig.axes[0].texts] == ["no lap"]
    assert_images(R.save_figure(fig, str(tmp_path / "ablation")))

    steps = np.arange(1, 301)
    curves = {m: [{"seed": seed, "env_steps": steps * 100.0 + seed,
                   "values": np.log(steps) * seed + (steps > 100) * -5.0,
                   "boundaries": [(10000.0 + seed, 2), (20000.0 + seed, 3)] if "tgrl" in m
                   else []} for seed in (1, 2, 3)] for m in ("mlt-tgrl", "mlt-rl", "cl-tgrl",
                                                             "cl-rl")}
    curves["cai2020"] = []
    fig = R.training_figure(curves, "episode_return", title="ring, tarmac")
    marks = [line for ax in fig.axes for line in ax.get_lines()
             if line.get_gid() == "stage-boundary"]
    assert len(marks) == 2 * 3 * 2  # Two tgrl methods, three seeds, two stage changes each.
    assert fig.axes[0].get_xlabel() == "env steps"
    assert_images(R.save_figure(fig, str(tmp_path / "training")))


# ----- (c) the client and the report against a stand-in server ----------------------------------

def trace(columns):
    names = list(columns)
    arrays = [np.asarray(columns[n], dtype=np.float64) for n in names]
    msg = pb.Trace(columns=names, rows=len(arrays[0]))
    msg.values.extend(np.concatenate(arrays).tolist())
    return msg


def lap_stats(**kw):
    return pb.LapStatistics(**kw)


def constructed_study():
    """studies/3 on track ring (tarmac): plan, mlt-tgrl seeds 1 and 2, cl-rl seed 1 (failed)."""
    nodes, _ = ring()
    lap_stat = dict(laps=2, completed_laps=2, completion_rate=1.0, sideslip_max_deg=20.0,
                    speed_max_mps=16.0, speed_avg_mps=12.0)
    cells = [
        pb.StudyCell(method="plan", track="ring", surface="surfaces/tarmac",
                     state=pb.STUDY_CELL_STATE_SUCCEEDED, plan="plans/1", evaluate_run="runs/1",
                     laps=["laps/1"], jobs=["jobs/1"],
                     statistics=lap_stats(laps=1, completed_laps=1, completion_rate=1.0,
                                          lap_time_min_s=20.0, lap_time_avg_s=20.0,
                                          sideslip_max_deg=25.0)),
        pb.StudyCell(method="mlt-tgrl", track="ring", surface="surfaces/tarmac", seed=1,
                     state=pb.STUDY_CELL_STATE_SUCCEEDED, plan="plans/1", train_run="runs/2",
                     evaluate_run="runs/4", laps=["laps/10", "laps/11"], env_steps=3000,
                     train_time_s=30.0, train_attempts=1, jobs=["jobs/2", "jobs/4"],
                     statistics=lap_stats(lap_time_min_s=24.0, lap_time_avg_s=25.0, **lap_stat)),
        pb.StudyCell(method="mlt-tgrl", track="ring", surface="surfaces/tarmac", seed=2,
                     state=pb.STUDY_CELL_STATE_SUCCEEDED, plan="plans/1", train_run="runs/3",
                     evaluate_run="runs/5", laps=["laps/12", "laps/13"], env_steps=3000,
                     train_time_s=34.0, train_attempts=1, jobs=["jobs/3", "jobs/5"],
                     statistics=lap_stats(lap_time_min_s=23.0, lap_time_avg_s=27.0, **lap_stat)),
        pb.StudyCell(method="cl-rl", track="ring", surface="surfaces/tarmac", seed=1,
                     state=pb.STUDY_CELL_STATE_FAILED, train_run="runs/6", jobs=["jobs/6"],
                     error={"code": 13, "message": "jobs/6 failed"}),
    ]
    study = pb.Study(name="studies/3", display_name="ring study", state=pb.STUDY_STATE_SUCCEEDED,
                     experiment="experiments/study-3", cells=cells, cells_done=4)
    study.spec.methods.extend(["plan", "mlt-tgrl", "cl-rl"])
    lap_trace = {"s_m": nodes["s_m"], "speed_mps": nodes["speed_mps"] * 0.9,
                 "sideslip_rad": nodes["sideslip_rad"] * 0.5, "steer_rad": nodes["steer_rad"],
                 "throttle_action": 0.5 + 0 * nodes["s_m"], "progress_m": nodes["s_m"]}
    # Per evaluation run: (lap, completed, lap time), fastest of all: laps/12 (23 s, seed 2).
    laps = {"runs/1": [("laps/1", True, 20.0)],
            "runs/4": [("laps/10", True, 24.0), ("laps/11", True, 26.0)],
            "runs/5": [("laps/12", True, 23.0), ("laps/13", True, 31.0)]}
    return study, nodes, lap_trace, laps


class StandIn(rpc.StudyServiceServicer, rpc.PlanServiceServicer, rpc.LapServiceServicer,
              rpc.TrackServiceServicer, rpc.RunServiceServicer):
    """StudyService (CreateStudy keeps each request; studies/3 the constructed study, studies/4
    one that goes on as a sequence of answers, studies/5 one that never ends), and the plan, laps,
    track and metrics that studies/3 names. Every call's metadata is kept."""

    def __init__(self):
        self.study, self.nodes, self.lap_trace, self.laps = constructed_study()
        self.requests = []
        self.metadata = []
        self.got_laps = []
        self.progress = [(0, pb.STUDY_STATE_RUNNING), (0, pb.STUDY_STATE_RUNNING),
                         (1, pb.STUDY_STATE_RUNNING), (2, pb.STUDY_STATE_SUCCEEDED)]
        self.lock = threading.Lock()

    def _keep(self, request, context):
        with self.lock:
            self.requests.append(request)
            self.metadata.append(dict(context.invocation_metadata()))

    def CreateStudy(self, request, context):
        self._keep(request, context)
        study = pb.Study()
        study.CopyFrom(request.study)
        study.name, study.state = "studies/9", pb.STUDY_STATE_RUNNING
        study.cells.add(method="plan", track="ring", surface="surfaces/tarmac",
                        state=pb.STUDY_CELL_STATE_PENDING)
        return study

    def GetStudy(self, request, context):
        self._keep(request, context)
        if request.name == "studies/3":
            return self.study
        if request.name == "studies/4":
            with self.lock:
                done, state = self.progress.pop(0) if len(self.progress) > 1 else self.progress[0]
            s = pb.Study(name="studies/4", state=state, cells_done=done)
            for _ in range(2):
                s.cells.add(method="classical", track="ring")
            return s
        if request.name == "studies/5":
            return pb.Study(name="studies/5", state=pb.STUDY_STATE_RUNNING,
                            cells=[pb.StudyCell(method="plan")])
        context.abort(grpc.StatusCode.NOT_FOUND, f"{request.name} not found")

    def ListStudies(self, request, context):
        self._keep(request, context)
        if not request.page_token:
            return pb.ListStudiesResponse(studies=[pb.Study(name="studies/5"),
                                                   pb.Study(name="studies/4")],
                                          next_page_token="p2")
        return pb.ListStudiesResponse(studies=[pb.Study(name="studies/3")])

    def CancelStudy(self, request, context):
        self._keep(request, context)
        return pb.Study(name=request.name, state=pb.STUDY_STATE_CANCELLED)

    def ResumeStudy(self, request, context):
        self._keep(request, context)
        return pb.Study(name=request.name, state=pb.STUDY_STATE_RUNNING)

    def GetPlan(self, request, context):
        self._keep(request, context)
        if request.name != "plans/1":
            context.abort(grpc.StatusCode.NOT_FOUND, f"{request.name} not found")
        return pb.Plan(name="plans/1", track="ring", surface="surfaces/tarmac", lap_time_s=20.0,
                       converged=True, nodes=trace(self.nodes))

    def ListLaps(self, request, context):
        self._keep(request, context)
        laps = [pb.Lap(name=n, run=request.run, track="ring", completed=c, lap_time_s=t)
                for n, c, t in sorted(self.laps.get(request.run, []), key=lambda x: x[2])
                if c or not request.completed_only]
        return pb.ListLapsResponse(laps=laps[:request.page_size or None])

    def GetLap(self, request, context):
        self._keep(request, context)
        with self.lock:
            self.got_laps.append(request.name)
        return pb.Lap(name=request.name, track="ring", completed=True, lap_time_s=23.0,
                      trace=trace(self.lap_trace))

    def GetTrack(self, request, context):
        self._keep(request, context)
        _, centreline = ring()
        return pb.Track(name="tracks/ring", length_m=float(centreline["s_m"][-1]), closed=True,
                        centreline=trace(centreline))

    def GetMetricHistory(self, request, context):
        self._keep(request, context)
        episodes = np.arange(1, 61)
        if request.key == "stage":
            values = np.where(episodes <= 20, 1, np.where(episodes <= 40, 2, 3))
        elif request.key == "env_steps":
            values = episodes * 50
        else:
            values = np.sqrt(episodes) * (2 if request.run == "runs/3" else 1)
        return pb.GetMetricHistoryResponse(steps=episodes.tolist(),
                                           values=values.astype(float).tolist())


@pytest.fixture(scope="module")
def standin():
    s = StandIn()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    for add in (rpc.add_StudyServiceServicer_to_server, rpc.add_PlanServiceServicer_to_server,
                rpc.add_LapServiceServicer_to_server, rpc.add_TrackServiceServicer_to_server,
                rpc.add_RunServiceServicer_to_server):
        add(s, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    s.target = f"127.0.0.1:{port}"
    yield s
    server.stop(grace=None)


def last_request(standin):
    with standin.lock:
        return standin.requests[-1]


def test_create_study_sends_the_spec_as_given(standin):
    with Client(standin.target) as c:
        study = c.create_study(
            ["plan", "mlt-tgrl"],
            ["senato", ("lkarting", 3), {"track": "vendrell", "seeds": 2},
             (("my-oval", "x_m,y_m\n0,0\n"), 4)],
            surfaces=["gravel", "surfaces/tarmac"], train_env_steps=200000, eval_laps=20,
            display_name="paper", experiment="paper-1", request_id="r1")
        assert isinstance(study, Study) and study.name == "studies/9" and study.id == 9
        assert study.state == "running" and not study.done
        assert [(cl.method, cl.state) for cl in study.cells] == [("plan", "pending")]
        req = last_request(standin)
        assert req.request_id == "r1" and req.study.display_name == "paper"
        assert req.study.experiment == "experiments/paper-1"
        spec = req.study.spec
        assert list(spec.methods) == ["plan", "mlt-tgrl"]
        assert [(t.track.track, t.track.csv_name, t.HasField("seeds") and t.seeds)
                for t in spec.tracks] == [("tracks/senato", "", False),
                                          ("tracks/lkarting", "", 3), ("tracks/vendrell", "", 2),
                                          ("", "my-oval", 4)]
        assert spec.tracks[3].track.csv == "x_m,y_m\n0,0\n"
        assert list(spec.surfaces) == ["surfaces/gravel", "surfaces/tarmac"]
        assert spec.WhichOneof("budget") == "train_env_steps" and spec.train_env_steps == 200000
        assert spec.eval_laps == 20 and spec.HasField("eval_laps")
        # Unset settings are not sent: the server's defaults apply.
        assert not spec.HasField("max_parallel_jobs") and not spec.HasField("checkpoint_every")
        assert not spec.overlap

        c.create_study("classical", ["senato"], train_time_s=90.5, max_parallel_jobs=4,
                       checkpoint_every=0, overlap=True)
        spec = last_request(standin).study.spec
        assert list(spec.methods) == ["classical"] and spec.WhichOneof("budget") == "train_time_s"
        assert spec.train_time_s == 90.5 and spec.max_parallel_jobs == 4 and spec.overlap
        assert spec.HasField("checkpoint_every") and spec.checkpoint_every == 0  # A zero is sent.
        assert not spec.HasField("eval_laps") and list(spec.surfaces) == []
        assert last_request(standin).study.experiment == ""

        with pytest.raises(ValueError, match="one training budget"):
            c.create_study(["mlt-tgrl"], ["senato"], train_env_steps=1, train_time_s=1.0)
        with pytest.raises(TypeError, match="keys track and seeds"):
            c.create_study(["plan"], [{"name": "senato"}])


def test_get_list_cancel_resume_study(standin):
    with Client(standin.target) as c:
        for ref in (3, "3", "studies/3"):
            s = c.get_study(ref)
            assert s.name == "studies/3" and s.state == "succeeded" and s.done
        assert c.get_study(s).name == "studies/3"  # A Study names itself.
        assert len(s.cells) == 4 and s.progress == 1.0
        cell = s.cells[1]
        assert isinstance(cell, StudyCell) and cell.done
        assert (cell.method, cell.seed, cell.surface, cell.state, cell.train_run) == (
            "mlt-tgrl", 1, "surfaces/tarmac", "succeeded", "runs/2")
        assert cell.statistics.lap_time_min_s == 24.0 and cell.laps == ["laps/10", "laps/11"]
        failed = s.cells[3]
        assert failed.state == "failed" and failed.statistics is None
        assert failed.error.code == grpc.StatusCode.INTERNAL and failed.error.message == \
            "jobs/6 failed"
        assert [x.seed for x in s.cells_where(method="mlt-tgrl", surface="tarmac")] == [1, 2]
        assert s.cells_where(state="failed") == [failed]
        with pytest.raises(NotFound):
            c.get_study(42)
        assert [x.name for x in c.list_studies()] == ["studies/5", "studies/4", "studies/3"]
        assert [x.name for x in c.list_studies(limit=1)] == ["studies/5"]
        assert c.cancel_study(3).state == "cancelled"
        assert last_request(standin).name == "studies/3"
        assert c.resume_study("studies/3").state == "running"


def test_wait_study_polls_until_it_ends_and_reports_changes(standin):
    seen = []
    with Client(standin.target) as c:
        final = c.wait_study(4, poll_s=0.01, on_progress=lambda s: seen.append(
            (s.cells_done, s.state)))
        assert final.state == "succeeded" and final.done and final.cells_done == 2
        # The repeated answer (0 of 2, running) is reported once.
        assert seen == [(0, "running"), (1, "running"), (2, "succeeded")]
        with pytest.raises(TimeoutError, match=r"studies/5: still running .*0/1 cells done"):
            c.wait_study(5, timeout_s=0.2, poll_s=0.05)
        with pytest.raises(NotFound):
            c.wait_study(42, poll_s=0.01)


def test_report_from_the_server(standin, tmp_path):
    out = str(tmp_path / "report")
    with Client(standin.target) as c:
        paths = R.build_report(c, 3, out)
    names = sorted(os.path.relpath(p, out) for p in paths)
    assert names == sorted(["table.md", "table.csv", "ablation.csv", "cells.csv"] + [
        f"figures/{kind}-ring-tarmac.{ext}" for kind in ("plan", "laps", "ablation", "training")
        for ext in ("png", "svg")])
    for p in paths:
        assert os.path.getsize(p) > 0
    table = list(csv.DictReader(open(os.path.join(out, "table.csv"))))
    assert [t["method"] for t in table] == ["plan", "mlt-tgrl", "cl-rl"]
    assert float(table[1]["lap_time_avg_s_mean"]) == 26.0
    assert float(table[1]["lap_time_avg_s_sd"]) == pytest.approx(math.sqrt(2.0))
    assert (table[2]["n"], table[2]["cells"], table[2]["lap_time_avg_s_mean"]) == ("0", "1", "")
    cells = list(csv.DictReader(open(os.path.join(out, "cells.csv"))))
    assert [c["state"] for c in cells] == ["succeeded", "succeeded", "succeeded", "failed"]
    assert cells[3]["error"] == "jobs/6 failed"
    # The driven lap: the fastest completed one of mlt-tgrl's seeds (laps/12, seed 2).
    assert standin.got_laps[-1] == "laps/12"
    with open(os.path.join(out, "figures", "laps-ring-tarmac.svg")) as f:
        assert "mlt-tgrl seed 2 (23.00 s)" in f.read()


def test_report_command_line_with_a_token(standin, tmp_path):
    """python3 -m driftlab.report as driftctl runs it: the package from PYTHONPATH, the
    server and token from flags; nothing written to $HOME."""
    token = tmp_path / "token"
    token.write_text("secret-token\n")
    token.chmod(0o600)
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items()
           if not k.startswith("DRIFTLAB_") and k not in ("MPLCONFIGDIR", "PYTHONPATH")}
    if os.environ.get("DRIFTLAB_PY_STUBS"):
        env["DRIFTLAB_PY_STUBS"] = os.environ["DRIFTLAB_PY_STUBS"]
    env.update(PYTHONPATH=PACKAGE, HOME=str(home))
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "driftlab.report", "studies/3", "--out", str(out),
                          "--server", standin.target, "--token-file", str(token)],
                         env=env, cwd=str(tmp_path), capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    printed = run.stdout.split()
    assert str(out / "table.md") in printed and len(printed) == 12
    assert all(os.path.isfile(p) for p in printed)
    assert "Bearer secret-token" in standin.metadata[-1].get("authorization", "")
    assert os.listdir(home) == []

    missing = subprocess.run([sys.executable, "-m", "driftlab.report", "42", "--out",
                              str(tmp_path / "none"), "--server", standin.target],
                             env=env, capture_output=True, text=True, timeout=60)
    assert missing.returncode == 1 and "studies/42 not found" in missing.stderr
