#!/usr/bin/python3
"""Our study's table beside the paper's (its Table "resultsTable": Lkarting, Willow Springs and
Nelson Ledges; MLT planning, MLT+TgRL, a human driver and Cai_DRIFT), as Markdown on stdout.

usage: scripts/paper_comparison.py docs/results/table.csv [--surface gravel] > comparison.md

Our rows come from a study report's table.csv (driftctl study report): each entry the mean over
the seeds whose cell succeeded, lap times over those with a completed lap, "—" where no lap
completed. senato stands in for Lkarting (docs/paper-notes.md). The paper's numbers are copied
from its table; it gives no spread and no completion rate.
"""
import argparse
import csv
import sys

# Track, method: lap min, lap avg, sideslip max, sideslip avg of lap max, speed max, speed avg,
# yaw error max, yaw error avg, L.O. max, L.O. avg (None: "-" in the paper).
PAPER = {
    "Lkarting": {
        "MLT Planning": (33.1, None, 29.9, 29.8, 25.0, 13.1, 0, 0, 3.0, 2.7),
        "MLT+TgRL": (37.2, 45.4, 23.5, 15.9, 33.8, 9.7, 10.0, 6.2, 0.1, -0.2),
        "Human Driver": (51.3, 54.2, 14.6, 10.4, 24.3, 8.0, 22.4, 12.1, -0.7, -1.0),
        "Cai_DRIFT": (47.6, 51.2, 17.8, 16.3, 28.6, 8.4, 12.8, 7.2, -0.2, -0.6),
    },
    "Willow Springs": {
        "MLT Planning": (155, None, 29.9, None, 35.0, 20.1, 0, 0, 2.7, 1.9),
        "MLT+TgRL": (181.1, 197.5, 18.2, 17.2, 38.8, 17.6, 13.8, 8.9, 0.5, 0.2),
        "Human Driver": (202.9, 210.0, 11.1, 6.4, 33.4, 15.6, 21.1, 14.2, 1.2, -0.2),
        "Cai_DRIFT": (193.1, 197.7, 15.2, 14.3, 42.6, 17.9, 11.1, 9.2, 0.6, 0.3),
    },
    "Nelson Ledges": {
        "MLT Planning": (142, None, 29.9, None, 35.0, 25.4, 0, 0, 3.1, 2.1),
        "MLT+TgRL": (158.8, 169.2, 19.1, 18.2, 44.0, 22.1, 9.6, 5.1, -0.5, -0.7),
        "Human Driver": (180.2, 196.5, 9.2, 5.6, 39.8, 18.7, 17.1, 10.2, -1.5, -2.0),
        "Cai_DRIFT": (171.1, 174.5, 14.0, 11.8, 41.0, 24.4, 11.1, 7.0, 0.1, -1.1),
    },
}
OUR_TRACK = {"Lkarting": "senato", "Willow Springs": "willow_springs_big_willow",
             "Nelson Ledges": "nelson_ledges"}
# The paper's methods and ours that answer to them; then ours that the paper has not.
OURS = [("MLT Planning", "plan"), ("MLT+TgRL", "mlt-tgrl"), ("Human Driver", None),
        ("Cai_DRIFT", "cai2020"), (None, "nmpc"), (None, "classical")]
KEYS = ["lap_time_min_s", "lap_time_avg_s", "sideslip_max_deg", "sideslip_avg_of_lap_max_deg",
        "speed_max_mps", "speed_avg_mps", "yaw_error_max_deg", "yaw_error_avg_deg",
        "offset_max_m", "offset_avg_m"]
DECIMALS = [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]
HEADER = ["method", "who", "completion", "lap min (s)", "lap avg (s)", "sideslip max (deg)",
          "sideslip avg laps (deg)", "speed max (m/s)", "speed avg (m/s)", "yaw err max (deg)",
          "yaw err avg (deg)", "L.O. max (m)", "L.O. avg (m)", "lap progress", "seeds (n)"]


def fmt(v, d, signed=False):
    if v is None or v == "":
        return "—"
    v = float(v)
    return f"{v:+.{d}f}" if signed else f"{v:.{d}f}"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("table_csv")
    p.add_argument("--surface", action="append",
                   help="our surfaces to show (default: every one in the table)")
    args = p.parse_args()
    with open(args.table_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    surfaces = args.surface or sorted({r["surface"] for r in rows}, key=lambda s: s != "gravel")
    out = []
    for paper_track, ours in OUR_TRACK.items():
        for surface in surfaces:
            here = {r["method"]: r for r in rows if r["track"] == ours and r["surface"] == surface}
            if not here:
                continue
            out += [f"### {paper_track} (paper, CARLA) / {ours} on {surface} (ours)", "",
                    "| " + " | ".join(HEADER) + " |", "|" + "---|" * len(HEADER)]
            for paper_name, our_name in OURS:
                if paper_name is not None:
                    vals = PAPER[paper_track][paper_name]
                    cells = [paper_name, "paper", "—"] + [
                        fmt(v, d, signed=k.startswith("offset"))
                        for v, d, k in zip(vals, DECIMALS, KEYS)] + ["—", "—"]
                    out.append("| " + " | ".join(cells) + " |")
                if our_name is not None and our_name in here:
                    r = here[our_name]
                    cells = [our_name, "ours", fmt(r["completion_rate_mean"], 2)] + [
                        fmt(r[f"{k}_mean"], d, signed=k.startswith("offset"))
                        for k, d in zip(KEYS, DECIMALS)] + [
                        fmt(r.get("progress_mean"), 2), f"{r['seeds']} ({r['n']})"]
                    out.append("| " + " | ".join(cells) + " |")
            out.append("")
    sys.stdout.write("\n".join(out))


if __name__ == "__main__":
    main()
