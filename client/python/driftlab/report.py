"""A study's report: the paper's results table and ablation (Sec. 5) and its figures, read from the
server on demand (nothing cached).

    /usr/bin/python3 -m driftlab.report STUDY --out DIR [--server HOST:PORT] [--ca CA.pem]
        [--tls] [--token-file FILE] [--client-cert C --client-key K] [--tls-server-name NAME]

STUDY: "studies/3" or 3. Each connection flag overrides its DRIFTLAB_* variable
(driftlab.connection: DRIFTLAB_SERVER, DRIFTLAB_CA, DRIFTLAB_TLS, DRIFTLAB_TOKEN,
DRIFTLAB_TOKEN_FILE, ...). Writes into DIR, and prints each path written on stdout:

  table.md, table.csv   one row per (track, surface, method): completion rate, lap time min/avg
                        (s), sideslip max / avg of per-lap maxima (deg), speed max/avg (m/s),
                        yaw-angle error max/avg (deg), lateral offset to the centreline max/avg
                        (m), each the mean and sample standard deviation over the cell's seeds
                        that succeeded; the seeds, env steps and training time per cell.
                        table.md also holds the ablation table.
  ablation.csv          the ablation: MLT/CL x TgRL/RL and the two mlt-tgrl ablations.
  cells.csv             every cell as the server reports it.
  figures/plan-T-S.*    the plan on the track, coloured by speed, cars where |sideslip| > 15 deg.
  figures/laps-T-S.*    speed, sideslip, steer, throttle along s: the plan against a driven lap.
  figures/ablation-T-S.*  lap time, max sideslip, mean lateral offset per method.
  figures/training-T-S.*  a training metric against env steps per method, seeds overlaid.
(T: track, S: surface; each figure as .png and .svg.)

The number-crunching (summarise_cells, ablation_rows, the CSV and Markdown writers) and the
figures (plan_figure, laps_figure, ablation_figure, training_figure) are functions of plain data;
build_report fetches that data and calls them. matplotlib (python3-matplotlib) is needed for the
figures only; MPLCONFIGDIR goes to a temporary folder when unset, so nothing is written to $HOME.
"""
from __future__ import annotations

import argparse
import atexit
import csv
import io
import math
import os
import re
import shutil
import sys
import tempfile
from typing import Any, Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

# ----- methods and columns ----------------------------------------------------------------------

# The table's order of methods; others follow in the order they first appear.
METHOD_ORDER = ("plan", "mlt-tgrl", "mlt-tgrl-tuned", "mlt-rl", "cl-tgrl", "cl-rl", "cai2020",
                "mlt-tgrl-no-end-reward", "mlt-tgrl-no-aas", "nmpc", "classical")

# The ablation's methods: (reference, controller, variant), as the paper's ablation names them.
ABLATION = {
    "mlt-tgrl": ("MLT", "TgRL", ""),
    "mlt-tgrl-tuned": ("MLT", "TgRL", "tuned"),
    "mlt-rl": ("MLT", "RL", ""),
    "cl-tgrl": ("CL", "TgRL", ""),
    "cl-rl": ("CL", "RL", ""),
    "mlt-tgrl-no-end-reward": ("MLT", "TgRL", "no end reward"),
    "mlt-tgrl-no-aas": ("MLT", "TgRL", "no AAS"),
}

# LapStatistics' columns as the table shows them: (key, header, decimals), in the paper's order.
STATISTICS = (
    ("completion_rate", "completion", 2),
    ("lap_time_min_s", "lap time min (s)", 2),
    ("lap_time_avg_s", "lap time avg (s)", 2),
    ("sideslip_max_deg", "sideslip max (deg)", 1),
    ("sideslip_avg_of_lap_max_deg", "sideslip avg of lap max (deg)", 1),
    ("speed_max_mps", "speed max (m/s)", 1),
    ("speed_avg_mps", "speed avg (m/s)", 1),
    ("yaw_error_max_deg", "yaw error max (deg)", 1),
    ("yaw_error_avg_deg", "yaw error avg (deg)", 1),
    ("offset_max_m", "L.O. max (m)", 2),
    ("offset_avg_m", "L.O. avg (m)", 2),
)
STATISTIC_KEYS = tuple(k for k, _, _ in STATISTICS)
# Columns that exist only for laps that reached the goal.
LAP_TIME_KEYS = ("lap_time_min_s", "lap_time_avg_s")
# Every LapStatistics field, as cells.csv has them.
RAW_STATISTIC_KEYS = ("laps", "completed_laps") + STATISTIC_KEYS

SPREAD_NOTE = ("Each entry: mean ± sample standard deviation (n − 1 in the denominator) over the "
               "seeds whose cell succeeded; n of N = those seeds of the seeds run. One seed "
               "shows its value alone. Lap times are over the seeds with at least one completed "
               "lap (their number in brackets when fewer than n); — : no lap completed. "
               "L.O.: the signed lateral offset to the centreline (left positive). Lap "
               "progress: the mean over a cell's laps of the share of the lap driven (1 for a "
               "completed lap), which ranks cells whose laps do not complete. Env steps "
               "and training time: per cell.")

NO_VALUE = "—"


# ----- cells as plain data ----------------------------------------------------------------------

def _bare(name: str) -> str:
    return name.split("/", 1)[1] if "/" in name else name


def cell_record(cell: Any) -> Dict[str, Any]:
    """A study cell as a plain dict: method, track, surface ("gravel"), seed, state
    ("succeeded", ...), statistics ({LapStatistics field: float}, or None unless it has some),
    env_steps, train_time_s, train_attempts, plan, train_run, evaluate_run, jobs, laps, error
    (the message, "" when none). `cell`: a driftlab.StudyCell, a StudyCell message or such a
    dict (returned as it is, with defaults for missing keys)."""
    if isinstance(cell, dict):
        rec = dict(cell)
    else:
        if not hasattr(cell, "message") and hasattr(cell, "DESCRIPTOR"):
            from driftlab.client import StudyCell
            cell = StudyCell(cell)
        stats = cell.statistics
        rec = {
            "method": cell.method, "track": cell.track, "surface": _bare(cell.surface),
            "seed": int(cell.seed), "state": cell.state,
            "statistics": ({k: float(getattr(stats, k)) for k in RAW_STATISTIC_KEYS}
                           if stats is not None else None),
            "env_steps": int(cell.env_steps), "train_time_s": float(cell.train_time_s),
            "train_attempts": int(cell.train_attempts), "plan": cell.plan,
            "train_run": cell.train_run, "evaluate_run": cell.evaluate_run,
            "jobs": list(cell.jobs), "laps": list(cell.laps),
            "error": cell.error.message if cell.error is not None else "",
        }
    defaults = {"progress": None, "surface": "tarmac", "seed": 0, "state": "succeeded",
                "statistics": None,
                "env_steps": 0, "train_time_s": 0.0, "train_attempts": 0, "plan": "",
                "train_run": "", "evaluate_run": "", "jobs": [], "laps": [], "error": ""}
    for key, value in defaults.items():
        rec.setdefault(key, value)
    rec["surface"] = _bare(rec["surface"] or "tarmac")
    return rec


def method_sort_key(method: str, first_seen: Dict[str, int]) -> Tuple[int, int]:
    """Orders methods as METHOD_ORDER, then the others as first seen."""
    if method in METHOD_ORDER:
        return (0, METHOD_ORDER.index(method))
    return (1, first_seen.get(method, 0))


def mean_sd(values: Sequence[float]) -> Dict[str, Any]:
    """{"mean", "sd", "n"}: the mean and the sample standard deviation (ddof 1) of values; mean
    None without values, sd None with fewer than two."""
    v = np.asarray(list(values), dtype=np.float64)
    n = int(v.size)
    return {"mean": float(v.mean()) if n else None,
            "sd": float(v.std(ddof=1)) if n >= 2 else None, "n": n}


def _completed(stats: Optional[Dict[str, float]]) -> bool:
    return bool(stats) and stats.get("completed_laps", 0) > 0


def summarise_cells(cells: Iterable[Any]) -> List[Dict[str, Any]]:
    """One row per (track, surface, method), tracks and surfaces in the order their cells come
    (a study's run order), methods as METHOD_ORDER then others as first seen. A row: track,
    surface, method, seeds (every cell's seed, sorted), cells (N), n (cells that succeeded),
    states ({state: count}), trained (whether any cell has a train run), and for each of
    STATISTIC_KEYS, env_steps and train_time_s a mean_sd over the succeeded cells; lap times over
    those with a completed lap only (mean None when none). cells: cell_record's inputs."""
    records = [cell_record(c) for c in cells]
    track_order: Dict[str, int] = {}
    surface_order: Dict[Tuple[str, str], int] = {}
    method_seen: Dict[str, int] = {}
    groups: Dict[Tuple[str, str, str], List[Dict[str, Any]]] = {}
    for rec in records:
        track_order.setdefault(rec["track"], len(track_order))
        surface_order.setdefault((rec["track"], rec["surface"]), len(surface_order))
        method_seen.setdefault(rec["method"], len(method_seen))
        groups.setdefault((rec["track"], rec["surface"], rec["method"]), []).append(rec)

    def key(group):
        track, surface, method = group
        return (track_order[track], surface_order[(track, surface)],
                method_sort_key(method, method_seen))

    rows = []
    for group in sorted(groups, key=key):
        members = groups[group]
        ok = [r for r in members if r["state"] == "succeeded" and r["statistics"]]
        states: Dict[str, int] = {}
        for r in members:
            states[r["state"]] = states.get(r["state"], 0) + 1
        row = {"track": group[0], "surface": group[1], "method": group[2],
               "seeds": sorted(int(r["seed"]) for r in members), "cells": len(members),
               "n": len(ok), "states": states,
               "trained": any(r["train_run"] for r in members)}
        for k in STATISTIC_KEYS:
            source = [r for r in ok if _completed(r["statistics"])] if k in LAP_TIME_KEYS else ok
            row[k] = mean_sd([r["statistics"][k] for r in source])
        row["progress"] = mean_sd([r["progress"] for r in ok if r["progress"] is not None])
        row["env_steps"] = mean_sd([r["env_steps"] for r in ok])
        row["train_time_s"] = mean_sd([r["train_time_s"] for r in ok])
        rows.append(row)
    return rows


def ablation_rows(rows: Iterable[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The summary rows of the ablation's methods (ABLATION), in their table order, each with
    reference ("MLT"/"CL"), controller ("TgRL"/"RL") and variant ("", "no end reward",
    "no AAS") added."""
    out = []
    for row in rows:
        if row["method"] in ABLATION:
            ref, ctl, variant = ABLATION[row["method"]]
            out.append(dict(row, reference=ref, controller=ctl, variant=variant))
    return out


def track_surfaces(rows: Iterable[Dict[str, Any]]) -> List[Tuple[str, str]]:
    """The (track, surface) pairs of rows, in their order."""
    out: List[Tuple[str, str]] = []
    for row in rows:
        if (row["track"], row["surface"]) not in out:
            out.append((row["track"], row["surface"]))
    return out


# ----- tables -----------------------------------------------------------------------------------

def format_entry(entry: Dict[str, Any], decimals: int, of_n: Optional[int] = None,
                 thousands: bool = False) -> str:
    """ "45.40 ± 1.20", "45.40" (one value), "—" (none); " (2)" added when the values are fewer
    than of_n."""
    if entry["mean"] is None:
        return NO_VALUE
    fmt = f"{{:{',' if thousands else ''}.{decimals}f}}"
    text = fmt.format(entry["mean"])
    if entry["sd"] is not None:
        text += " ± " + fmt.format(entry["sd"])
    if of_n is not None and entry["n"] < of_n:
        text += f" ({entry['n']})"
    return text


def format_seeds(seeds: Sequence[int]) -> str:
    """ "1–3" for consecutive seeds, else "1, 2, 5"."""
    s = sorted(set(int(x) for x in seeds))
    if len(s) > 2 and s == list(range(s[0], s[-1] + 1)):
        return f"{s[0]}–{s[-1]}"
    return ", ".join(map(str, s))


def _md_table(header: Sequence[str], lines: Sequence[Sequence[str]]) -> List[str]:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(cells) + " |" for cells in lines]
    return out


def _row_cells(row: Dict[str, Any]) -> List[str]:
    cells = [row["method"], format_seeds(row["seeds"]), f"{row['n']} of {row['cells']}"]
    for k, _, decimals in STATISTICS:
        cells.append(format_entry(row[k], decimals, of_n=row["n"] if k in LAP_TIME_KEYS
                                  else None))
    cells.append(format_entry(row.get("progress", mean_sd([])), 2))
    if row["trained"]:
        cells.append(format_entry(row["env_steps"], 0, thousands=True))
        cells.append(format_entry(row["train_time_s"], 1))
    else:
        cells += [NO_VALUE, NO_VALUE]
    return cells


def markdown_report(rows: List[Dict[str, Any]], title: str = "") -> str:
    """table.md: per (track, surface) the results table, then the ablation table."""
    out = [f"# {title}" if title else "# Study results", "", SPREAD_NOTE, ""]
    header = (["method", "seeds", "n"] + [h for _, h, _ in STATISTICS] +
              ["lap progress", "env steps / cell", "train time / cell (s)"])
    for track, surface in track_surfaces(rows):
        out += [f"## {track}, {surface}", ""]
        out += _md_table(header, [_row_cells(r) for r in rows
                                  if (r["track"], r["surface"]) == (track, surface)])
        out.append("")
    out += ["# Ablation", "",
            "MLT / CL: the reference (the minimum-lap-time plan / the centreline); TgRL / RL: "
            "track-guided curriculum / the circuit only. Entries as above.", ""]
    ablation = ablation_rows(rows)
    if not ablation:
        out += ["(The study has none of the ablation's methods: " + ", ".join(ABLATION) + ".)",
                ""]
    header = ["method", "reference", "controller", "variant", "n", "lap time avg (s)",
              "sideslip max (deg)", "L.O. avg (m)", "completion", "lap progress"]
    for track, surface in track_surfaces(ablation):
        out += [f"## {track}, {surface}", ""]
        lines = []
        for r in ablation:
            if (r["track"], r["surface"]) != (track, surface):
                continue
            lines.append([r["method"], r["reference"], r["controller"], r["variant"] or NO_VALUE,
                          f"{r['n']} of {r['cells']}",
                          format_entry(r["lap_time_avg_s"], 2, of_n=r["n"]),
                          format_entry(r["sideslip_max_deg"], 1),
                          format_entry(r["offset_avg_m"], 2),
                          format_entry(r["completion_rate"], 2),
                          format_entry(r.get("progress", mean_sd([])), 2)])
        out += _md_table(header, lines)
        out.append("")
    return "\n".join(out)


def _num(x: Optional[float]) -> str:
    return "" if x is None else f"{x:.10g}"


def _csv_text(header: Sequence[str], lines: Iterable[Sequence[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for line in lines:
        w.writerow(line)
    return buf.getvalue()


def summary_csv(rows: Iterable[Dict[str, Any]], extra: Sequence[str] = ()) -> str:
    """table.csv (or, with extra=("reference", "controller", "variant"), ablation.csv): track,
    surface, method, the extra columns, seeds (space-separated), cells, n, then KEY_mean and
    KEY_sd of every statistic (empty where there is no value: no completed lap, or sd of one
    seed), lap_time_n (seeds with a completed lap), env_steps_mean/_sd, train_time_s_mean/_sd
    (empty for a method without training)."""
    header = ["track", "surface", "method", *extra, "seeds", "cells", "n"]
    for k in STATISTIC_KEYS:
        header += [f"{k}_mean", f"{k}_sd"]
    header += ["lap_time_n", "progress_mean", "progress_sd", "env_steps_mean", "env_steps_sd",
               "train_time_s_mean", "train_time_s_sd"]
    lines = []
    for r in rows:
        line = [r["track"], r["surface"], r["method"], *[r[e] for e in extra],
                " ".join(map(str, r["seeds"])), r["cells"], r["n"]]
        for k in STATISTIC_KEYS:
            line += [_num(r[k]["mean"]), _num(r[k]["sd"])]
        line.append(r["lap_time_min_s"]["n"])
        progress = r.get("progress", mean_sd([]))
        line += [_num(progress["mean"]), _num(progress["sd"])]
        for k in ("env_steps", "train_time_s"):
            line += ([_num(r[k]["mean"]), _num(r[k]["sd"])] if r["trained"] else ["", ""])
        lines.append(line)
    return _csv_text(header, lines)


def cells_csv(cells: Iterable[Any]) -> str:
    """cells.csv: one line per cell as the server reports it (method, track, surface, seed,
    state, every LapStatistics field, env_steps, train_time_s, train_attempts, plan, train_run,
    evaluate_run, jobs, laps (space-separated), error). Statistics are empty unless the cell has
    them; lap times empty when no lap completed."""
    header = (["method", "track", "surface", "seed", "state", *RAW_STATISTIC_KEYS, "env_steps",
               "train_time_s", "train_attempts", "plan", "train_run", "evaluate_run", "jobs",
               "laps", "error"])
    lines = []
    for c in map(cell_record, cells):
        stats = c["statistics"]
        values = []
        for k in RAW_STATISTIC_KEYS:
            if stats is None or (k in LAP_TIME_KEYS and not _completed(stats)):
                values.append("")
            elif k in ("laps", "completed_laps"):
                values.append(int(stats[k]))
            else:
                values.append(_num(stats[k]))
        lines.append([c["method"], c["track"], c["surface"], c["seed"], c["state"], *values,
                      c["env_steps"], _num(c["train_time_s"]), c["train_attempts"], c["plan"],
                      c["train_run"], c["evaluate_run"], " ".join(c["jobs"]),
                      " ".join(c["laps"]), c["error"]])
    return _csv_text(header, lines)


# ----- geometry and curves (plain arrays) -------------------------------------------------------

CAR_LENGTH_M = 4.4
CAR_WIDTH_M = 1.8
DRIFT_SIDESLIP_DEG = 15.0


def track_edges(centreline: Dict[str, np.ndarray]) -> Tuple[np.ndarray, np.ndarray]:
    """The left and right edges ((n, 2) arrays) of a centreline (x_m, y_m, heading_rad,
    width_left_m, width_right_m): the centre plus width_left_m, minus width_right_m, along the
    left normal (-sin heading, cos heading)."""
    x, y, h = centreline["x_m"], centreline["y_m"], centreline["heading_rad"]
    nx, ny = -np.sin(h), np.cos(h)
    wl, wr = centreline["width_left_m"], centreline["width_right_m"]
    return (np.column_stack([x + wl * nx, y + wl * ny]),
            np.column_stack([x - wr * nx, y - wr * ny]))


def car_indices(s_m: np.ndarray, sideslip_rad: np.ndarray,
                threshold_deg: float = DRIFT_SIDESLIP_DEG, spacing_m: float = 0.0) -> np.ndarray:
    """The nodes at which to draw the car: those with |sideslip| > threshold_deg, and with
    spacing_m > 0 only those at least spacing_m along s after the last one drawn."""
    drifting = np.flatnonzero(np.abs(np.degrees(np.asarray(sideslip_rad))) > threshold_deg)
    if spacing_m <= 0.0:
        return drifting
    kept: List[int] = []
    for i in drifting:
        if not kept or s_m[i] - s_m[kept[-1]] >= spacing_m:
            kept.append(int(i))
    return np.asarray(kept, dtype=np.int64)


def car_corners(x_m: float, y_m: float, yaw_rad: float, length_m: float = CAR_LENGTH_M,
                width_m: float = CAR_WIDTH_M) -> np.ndarray:
    """The four corners ((4, 2) array, counter-clockwise from the front left) of a car
    length_m x width_m centred at (x_m, y_m), its long axis along yaw_rad."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    local = np.array([[length_m / 2, width_m / 2], [-length_m / 2, width_m / 2],
                      [-length_m / 2, -width_m / 2], [length_m / 2, -width_m / 2]])
    return local @ np.array([[c, s], [-s, c]]) + np.array([x_m, y_m])


def stage_boundaries(stage_steps: np.ndarray, stage_values: np.ndarray,
                     env_step_steps: np.ndarray, env_step_values: np.ndarray
                     ) -> List[Tuple[float, int]]:
    """(env steps, new stage) where the curriculum stage changes: the `stage` metric (step =
    episode) changes between two episodes; the env steps are those done by the end of the
    episode before (the `env_steps` metric, interpolated between its episodes)."""
    st = np.asarray(stage_values)
    out = []
    for i in np.flatnonzero(np.diff(st) != 0) + 1:
        x = float(np.interp(stage_steps[i - 1], env_step_steps, env_step_values))
        out.append((x, int(st[i])))
    return out


def break_wraps(s_m: np.ndarray, values: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(s, values) with a NaN put in wherever s goes back (a closed track's lap crossing the
    line), so that a plot does not draw a line back across the whole lap."""
    s, v = np.asarray(s_m, dtype=np.float64), np.asarray(values, dtype=np.float64)
    back = np.flatnonzero(np.diff(s) < 0) + 1
    return np.insert(s, back, np.nan), np.insert(v, back, np.nan)


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """The mean of each value and the window - 1 before it (fewer at the start)."""
    v = np.asarray(values, dtype=np.float64)
    if window <= 1 or v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    idx = np.arange(1, v.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


# ----- figures (plain data in, matplotlib Figures out) ------------------------------------------

_MPL_READY = False


def _mpl():
    """matplotlib, with MPLCONFIGDIR in a temporary folder (removed at exit) unless it is set."""
    global _MPL_READY
    if not _MPL_READY:
        if not os.environ.get("MPLCONFIGDIR"):
            d = tempfile.mkdtemp(prefix="driftlab-mpl-")
            os.environ["MPLCONFIGDIR"] = d
            atexit.register(shutil.rmtree, d, True)
        _MPL_READY = True
    import matplotlib
    return matplotlib


def _figure(figsize):
    _mpl()
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, base: str) -> List[str]:
    """Writes fig as base.png (150 dpi) and base.svg; returns both paths."""
    os.makedirs(os.path.dirname(os.path.abspath(base)), exist_ok=True)
    paths = [base + ".png", base + ".svg"]
    fig.savefig(paths[0], dpi=150)
    fig.savefig(paths[1], metadata={"Date": None})
    return paths


def plan_figure(nodes: Dict[str, np.ndarray], centreline: Optional[Dict[str, np.ndarray]] = None,
                closed: bool = True, title: str = "",
                threshold_deg: float = DRIFT_SIDESLIP_DEG, car_spacing_m: float = 0.0):
    """The paper's planning figure: the plan's path (nodes: x_m, y_m, yaw_rad, speed_mps,
    sideslip_rad, s_m) coloured by speed with a colour bar, the track's edges (from its
    centreline; none when None), equal aspect, and the car (CAR_LENGTH_M x CAR_WIDTH_M, along
    yaw) at car_indices(s_m, sideslip_rad, threshold_deg, car_spacing_m); each car is a patch
    with gid "car"."""
    fig = _figure((8.0, 7.0))  # First: it points matplotlib at its config folder.
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Polygon
    ax = fig.add_subplot()
    handles = []
    if centreline:
        for edge in track_edges(centreline):
            xy = np.vstack([edge, edge[:1]]) if closed else edge
            ax.plot(xy[:, 0], xy[:, 1], color="0.25", linewidth=0.8)
        handles.append(Line2D([], [], color="0.25", linewidth=0.8, label="track edges"))
    x, y, v = nodes["x_m"], nodes["y_m"], nodes["speed_mps"]
    pts = np.column_stack([x, y])
    segments = np.stack([pts[:-1], pts[1:]], axis=1)
    lc = LineCollection(segments, cmap="viridis", linewidths=2.0)
    lc.set_array(0.5 * (v[:-1] + v[1:]) if len(v) > 1 else v)
    ax.add_collection(lc)
    fig.colorbar(lc, ax=ax, label="speed (m/s)", shrink=0.8)
    cars = car_indices(nodes["s_m"], nodes["sideslip_rad"], threshold_deg, car_spacing_m)
    for i in cars:
        ax.add_patch(Polygon(car_corners(x[i], y[i], nodes["yaw_rad"][i]), closed=True,
                             facecolor=(0.85, 0.2, 0.1, 0.35), edgecolor=(0.7, 0.1, 0.0),
                             linewidth=0.6, gid="car"))
    if len(cars):
        handles.append(Polygon(np.zeros((4, 2)), facecolor=(0.85, 0.2, 0.1, 0.35),
                               edgecolor=(0.7, 0.1, 0.0),
                               label=f"car ({CAR_LENGTH_M} m x {CAR_WIDTH_M} m) where "
                                     f"|sideslip| > {threshold_deg:g} deg"))
    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if handles:
        ax.legend(handles=handles, loc="best", fontsize="small")
    if title:
        ax.set_title(title)
    return fig


def laps_figure(plan: Optional[Dict[str, np.ndarray]], lap: Optional[Dict[str, np.ndarray]],
                lap_label: str = "driven lap", title: str = ""):
    """The paper's test figure: speed (m/s), sideslip (deg), steer (deg) and throttle along s
    (m), the plan (nodes: s_m, speed_mps, sideslip_rad, steer_rad, slip_ratio) against a driven
    lap (trace: s_m, speed_mps, sideslip_rad, steer_rad, throttle_action); either may be None.
    The plan has no throttle: its slip ratio goes on the throttle panel's right axis."""
    fig = _figure((9.0, 9.0))
    axes = fig.subplots(4, 1, sharex=True)
    panels = (("speed_mps", "speed (m/s)", 1.0), ("sideslip_rad", "sideslip (deg)", 180 / np.pi),
              ("steer_rad", "steer (deg)", 180 / np.pi))
    for ax, (key, label, scale) in zip(axes, panels):
        if plan and key in plan:
            ax.plot(plan["s_m"], plan[key] * scale, color="C0", label="MLT plan")
        if lap and key in lap:
            ax.plot(*break_wraps(lap["s_m"], lap[key] * scale), color="C3", linewidth=0.9,
                    label=lap_label)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    ax = axes[3]
    if lap and "throttle_action" in lap:
        ax.plot(*break_wraps(lap["s_m"], lap["throttle_action"]), color="C3", linewidth=0.9,
                label=f"{lap_label}: throttle action")
    ax.set_ylabel("throttle action")
    ax.grid(alpha=0.3)
    if plan and "slip_ratio" in plan:
        twin = ax.twinx()
        twin.plot(plan["s_m"], plan["slip_ratio"], color="C0", linestyle="--",
                  label="MLT plan: slip ratio (no throttle in the plan)")
        twin.set_ylabel("plan slip ratio")
        lines = ax.get_lines() + twin.get_lines()
        ax.legend(lines, [line.get_label() for line in lines], loc="best", fontsize="small")
    elif ax.get_lines():
        ax.legend(loc="best", fontsize="small")
    axes[3].set_xlabel("s (m)")
    if axes[0].get_lines():
        axes[0].legend(loc="best", fontsize="small")
    if not plan and not lap:
        axes[0].text(0.5, 0.5, "no plan and no lap", transform=axes[0].transAxes,
                     ha="center", va="center")
    if title:
        fig.suptitle(title)
    return fig


def ablation_figure(rows: Sequence[Dict[str, Any]], title: str = ""):
    """The paper's ablation bars for one track and surface: lap time avg (s), max sideslip (deg)
    and mean lateral offset (m) per method (rows: summarise_cells' rows), error bars the sample
    standard deviation over seeds. A method without a value (no completed lap; no cell that
    succeeded) gets an empty hatched bar with gid "no-lap" and the words "no lap" / "no data"."""
    fig = _figure((max(6.0, 1.0 + 0.9 * len(rows)) * 1.0, 8.0))
    axes = fig.subplots(3, 1, sharex=True)
    methods = [r["method"] for r in rows]
    xs = np.arange(len(rows))
    panels = (("lap_time_avg_s", "lap time avg (s)"), ("sideslip_max_deg", "sideslip max (deg)"),
              ("offset_avg_m", "lateral offset avg (m)"))
    for ax, (key, label) in zip(axes, panels):
        means = [r[key]["mean"] for r in rows]
        known = [m for m in means if m is not None]
        top = max([abs(m) for m in known], default=1.0) or 1.0
        for i, r in enumerate(rows):
            e = r[key]
            if e["mean"] is None:
                ax.bar(xs[i], top, color="none", edgecolor="0.5", hatch="//", gid="no-lap")
                ax.text(xs[i], top * 0.5, "no lap" if r["n"] else "no data", ha="center",
                        va="center", rotation=90, fontsize="small")
            else:
                ax.bar(xs[i], e["mean"], color=f"C{i % 10}",
                       yerr=e["sd"] if e["sd"] is not None else None, capsize=3)
        ax.set_ylabel(label)
        ax.grid(axis="y", alpha=0.3)
        ax.axhline(0.0, color="0.3", linewidth=0.6)
    axes[-1].set_xticks(xs)
    axes[-1].set_xticklabels(methods, rotation=30, ha="right")
    if title:
        fig.suptitle(title + "\n(error bars: sample standard deviation over seeds)")
    return fig


def training_figure(curves: Dict[str, List[Dict[str, Any]]], metric: str = "episode_return",
                    title: str = "", smooth_episodes: int = 10):
    """Training curves by curriculum stage, seeds overlaid: one panel per method (curves:
    {method: [{"seed", "env_steps", "values", "boundaries": [(env steps, new stage)]}]}), the
    metric against env steps per seed (faint: per episode; solid: the moving average over
    smooth_episodes), and each stage change as a dotted line and a triangle in the seed's
    colour."""
    methods = list(curves)
    ncols = min(3, max(1, len(methods)))
    nrows = max(1, math.ceil(len(methods) / ncols))
    fig = _figure((4.6 * ncols, 3.4 * nrows))
    axes = np.atleast_1d(fig.subplots(nrows, ncols, squeeze=False)).ravel()
    for ax, method in zip(axes, methods):
        runs = curves[method]
        if not runs:
            ax.text(0.5, 0.5, "no metrics", transform=ax.transAxes, ha="center", va="center")
        for k, run in enumerate(runs):
            colour = f"C{k % 10}"
            x, v = np.asarray(run["env_steps"]), np.asarray(run["values"])
            ax.plot(x, v, color=colour, alpha=0.2, linewidth=0.6)
            smooth = moving_average(v, smooth_episodes)
            ax.plot(x, smooth, color=colour, linewidth=1.2, label=f"seed {run['seed']}")
            for bx, stage in run.get("boundaries", []):
                ax.axvline(bx, color=colour, linestyle=":", linewidth=0.9)
                if x.size:
                    ax.plot([bx], [np.interp(bx, x, smooth)], marker="v", color=colour,
                            markersize=6, gid="stage-boundary")
        ax.set_title(method)
        ax.set_xlabel("env steps")
        # 150k, not 150000: long tick labels run into each other.
        from matplotlib.ticker import FuncFormatter
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
        if runs:
            ax.legend(loc="best", fontsize="x-small")
    for ax in axes[len(methods):]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title + f"\n({metric}; moving average over {smooth_episodes} episodes; "
                     "dotted lines and triangles: curriculum stage changes)")
    return fig


# ----- from the server --------------------------------------------------------------------------

def safe_name(text: str) -> str:
    """text with anything but letters, digits, '.', '_' and '-' replaced by '_' (a file name)."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", text) or "_"


def _lap_preference(records: Sequence[Dict[str, Any]]) -> List[str]:
    """The methods to take the driven lap from, in order: mlt-tgrl, then the others in the
    table's order (not the plan)."""
    seen: Dict[str, int] = {}
    for r in records:
        seen.setdefault(r["method"], len(seen))
    others = sorted((m for m in seen if m not in ("plan", "mlt-tgrl")),
                    key=lambda m: method_sort_key(m, seen))
    return (["mlt-tgrl"] if "mlt-tgrl" in seen else []) + others


def _who(method: str, seed: int) -> str:
    return f"{method} seed {seed}" if seed else method


def driven_lap(client, records: Sequence[Dict[str, Any]],
               warn: Callable[[str], None]) -> Tuple[Optional[Dict[str, np.ndarray]], str]:
    """The lap the test figure shows for one track and surface, with its label: the fastest
    completed evaluation lap of mlt-tgrl, else of the first method (table order) with one, else
    the farthest lap of the first method with laps. Laps are along s_m; where s_m goes back
    (a closed track's line) the plot breaks."""
    from driftlab.errors import DriftlabError
    ok = [r for r in records if r["state"] == "succeeded" and r["evaluate_run"]]
    order = _lap_preference(ok)
    for method in order:
        best = None
        for r in (r for r in ok if r["method"] == method):
            laps = client.list_laps(run=r["evaluate_run"], completed_only=True, limit=1)
            if laps and (best is None or laps[0].lap_time_s < best[0].lap_time_s):
                best = (laps[0], r)
        if best is not None:
            lap, r = best
            full = client.get_lap(lap.name)
            return full.trace, f"{_who(method, r['seed'])} ({lap.lap_time_s:.2f} s)"
    for method in order:
        best = None
        for r in (r for r in ok if r["method"] == method):
            for name in r["laps"]:
                try:
                    trace = client.get_lap(name).trace
                except DriftlabError as err:
                    warn(f"{name}: {err}")
                    continue
                key = "progress_m" if "progress_m" in trace else "s_m"
                reach = float(np.nanmax(trace[key])) if key in trace and trace[key].size else 0.0
                if best is None or reach > best[0]:
                    best = (reach, trace, r)
        if best is not None:
            reach, trace, r = best
            return trace, (f"{_who(method, r['seed'])} (farthest lap, {reach:.0f} m, "
                           "not completed)")
    return None, ""


def training_curves(client, records: Sequence[Dict[str, Any]], metric: str,
                    warn: Callable[[str], None]) -> Dict[str, List[Dict[str, Any]]]:
    """{method: [{"seed", "env_steps", "values", "boundaries"}]} of the train runs of records
    (one track and surface), from GetMetricHistory: `metric`, `env_steps` and `stage` (all
    per episode)."""
    from driftlab.errors import DriftlabError
    seen: Dict[str, int] = {}
    for r in records:
        if r["train_run"]:
            seen.setdefault(r["method"], len(seen))
    out: Dict[str, List[Dict[str, Any]]] = {}
    for method in sorted(seen, key=lambda m: method_sort_key(m, seen)):
        out[method] = []
        for r in sorted((r for r in records if r["method"] == method and r["train_run"]),
                        key=lambda r: r["seed"]):
            try:
                steps, values = client.metric_history(r["train_run"], metric)
                es_steps, es_values = client.metric_history(r["train_run"], "env_steps")
                st_steps, st_values = client.metric_history(r["train_run"], "stage")
            except DriftlabError as err:
                warn(f"{r['train_run']} ({method} seed {r['seed']}): {err}")
                continue
            if not steps.size or not es_steps.size:
                warn(f"{r['train_run']} ({method} seed {r['seed']}): no {metric} or env_steps "
                     "metrics yet")
                continue
            x = np.interp(steps, es_steps, es_values)
            out[method].append({"seed": r["seed"], "env_steps": x, "values": values,
                                "boundaries": stage_boundaries(st_steps, st_values, es_steps,
                                                               es_values)})
    return out


def _write(path: str, text: str, written: List[str]) -> None:
    with open(path, "w", encoding="utf-8", newline="") as f:
        f.write(text)
    written.append(path)


def add_lap_progress(client, records: Sequence[Dict[str, Any]],
                     warn: Callable[[str], None]) -> None:
    """Sets each succeeded cell's "progress": the mean over its laps of the share of the lap
    driven (progress_m at the end over the track's length; 1 for a completed lap, and for the
    plan's lap)."""
    from driftlab.errors import DriftlabError
    lengths: Dict[str, float] = {}
    for rec in records:
        if rec["state"] != "succeeded" or not rec["laps"]:
            continue
        if rec["method"] == "plan":
            rec["progress"] = 1.0
            continue
        try:
            if rec["track"] not in lengths:
                lengths[rec["track"]] = float(client.get_track(rec["track"]).length_m)
            done = {lap.name: lap.completed for lap in client.list_laps(run=rec["evaluate_run"])}
            shares = []
            for name in rec["laps"]:
                if done.get(name):
                    shares.append(1.0)
                    continue
                trace = client.get_lap(name).trace
                key = "progress_m" if "progress_m" in trace else "s_m"
                reach = float(np.nanmax(trace[key])) if trace.get(key) is not None and \
                    trace[key].size else 0.0
                shares.append(min(1.0, max(0.0, reach / lengths[rec["track"]])))
            rec["progress"] = float(np.mean(shares)) if shares else None
        except DriftlabError as err:
            warn(f"{_who(rec['method'], rec['seed'])}: lap progress: {err}")


def build_report(client, study, out_dir: str, metric: str = "episode_return",
                 car_spacing_m: float = 10.0, figures: bool = True,
                 warn: Optional[Callable[[str], None]] = None) -> List[str]:
    """Fetches the study (a name, number or Study) and what its cells name from the server, and
    writes the report into out_dir; returns the paths written. warn(message) gets what could not
    be drawn (default: stderr)."""
    from driftlab.errors import DriftlabError
    warn = warn or (lambda m: print(f"driftlab.report: {m}", file=sys.stderr))
    study = client.get_study(study)
    if study.state == "running":
        warn(f"{study.name} is still running ({study.cells_done} of {len(study.cells)} cells "
             "ended): the report shows the cells that succeeded so far")
    records = [cell_record(c) for c in study.cells]
    add_lap_progress(client, records, warn)
    rows = summarise_cells(records)
    os.makedirs(out_dir, exist_ok=True)
    written: List[str] = []
    title = study.display_name or study.name
    _write(os.path.join(out_dir, "table.md"),
           markdown_report(rows, f"{title} ({study.name}, {study.state})"), written)
    _write(os.path.join(out_dir, "table.csv"), summary_csv(rows), written)
    _write(os.path.join(out_dir, "ablation.csv"),
           summary_csv(ablation_rows(rows), extra=("reference", "controller", "variant")),
           written)
    _write(os.path.join(out_dir, "cells.csv"), cells_csv(records), written)
    if not figures:
        return written

    fig_dir = os.path.join(out_dir, "figures")
    tracks: Dict[str, Any] = {}
    for track, surface in track_surfaces(rows):
        here = [r for r in records if (r["track"], r["surface"]) == (track, surface)]
        tag = f"{safe_name(track)}-{safe_name(surface)}"
        label = f"{track}, {surface}"
        if track not in tracks:
            try:
                tracks[track] = client.get_track(track)
            except DriftlabError as err:
                warn(f"track {track}: {err} (its figures have no edges)")
                tracks[track] = None
        t = tracks[track]
        centreline = (t.centreline or None) if t is not None else None
        closed = bool(t.closed) if t is not None else True
        plan_name = next((r["plan"] for r in here if r["method"] == "plan" and r["plan"]),
                         next((r["plan"] for r in here if r["plan"]), ""))
        plan = None
        if plan_name:
            try:
                plan = client.get_plan(plan_name)
            except DriftlabError as err:
                warn(f"{plan_name}: {err}")
        if plan is not None and plan.nodes:
            fig = plan_figure(plan.nodes, centreline, closed=closed, car_spacing_m=car_spacing_m,
                              title=f"{label}: {plan.name}, lap time {plan.lap_time_s:.2f} s")
            written += save_figure(fig, os.path.join(fig_dir, f"plan-{tag}"))
        else:
            warn(f"{label}: no plan in the study's cells; no planning figure")
        lap, lap_label = driven_lap(client, here, warn)
        if plan is not None or lap is not None:
            fig = laps_figure(plan.nodes if plan is not None else None, lap, lap_label or "lap",
                              title=f"{label}: the MLT plan against {lap_label or 'no lap'}")
            written += save_figure(fig, os.path.join(fig_dir, f"laps-{tag}"))
        these = [r for r in rows if (r["track"], r["surface"]) == (track, surface)]
        written += save_figure(ablation_figure(these, title=label),
                               os.path.join(fig_dir, f"ablation-{tag}"))
        curves = training_curves(client, here, metric, warn)
        if curves:
            written += save_figure(training_figure(curves, metric, title=label),
                                   os.path.join(fig_dir, f"training-{tag}"))
    return written


# ----- the command ------------------------------------------------------------------------------

def main(argv: Optional[Sequence[str]] = None) -> int:
    from driftlab import connection
    from driftlab.client import Client
    from driftlab.errors import DriftlabError
    parser = argparse.ArgumentParser(
        prog="python3 -m driftlab.report",
        description="Writes a study's tables (table.md, table.csv, ablation.csv, cells.csv) and "
                    "figures (figures/*.png, *.svg) into a folder, from the server.")
    parser.add_argument("study", help='the study: "studies/3" or 3')
    parser.add_argument("--out", required=True, help="the folder to write (made if missing)")
    parser.add_argument("--curve-metric", default="episode_return",
                        help="the per-episode train metric of the training curves (default "
                             "episode_return; e.g. progress_m; docs/server.md)")
    parser.add_argument("--car-spacing-m", type=float, default=10.0,
                        help="least distance along s between two cars drawn on the planning "
                             "figure (default 10; 0: a car at every node with |sideslip| > "
                             "15 deg)")
    parser.add_argument("--no-figures", action="store_true", help="the tables only")
    parser.add_argument("--timeout-s", type=float, default=60.0, help="per call (default 60)")
    connection.add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        with Client(timeout_s=args.timeout_s, **connection.client_arguments(args)) as client:
            paths = build_report(client, args.study, args.out, metric=args.curve_metric,
                                 car_spacing_m=args.car_spacing_m, figures=not args.no_figures)
    except (DriftlabError, OSError, ValueError) as err:
        print(f"driftlab.report: {err}", file=sys.stderr)
        return 1
    for p in paths:
        print(p)
    return 0


if __name__ == "__main__":
    sys.exit(main())
