#!/usr/bin/python3
"""Largest gap between a running plan job's progress events, on the largest plan the server
accepts (issue 13: "long jobs report progress at least every few seconds").

  /usr/bin/python3 tools/progress_gaps.py [--server HOST:PORT] [--length-m 19900] [--ds-m 0.2]
                                          [--seconds 90]

Uploads a circle of --length-m metres (default: 99500 nodes at 0.2 m, under the 100000 limit),
plans it, watches the job for --seconds, cancels it, and prints the gaps between job events
(state/progress snapshots) from the first RUNNING one: max, median, and the text around the
largest. Needs a running driftlabd (./driftlab serve) and client/python on sys.path.
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "client",
                                "python"))
import driftlab  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--server", default=None)
    ap.add_argument("--length-m", type=float, default=19900.0)
    ap.add_argument("--ds-m", type=float, default=0.2)
    ap.add_argument("--seconds", type=float, default=90.0)
    a = ap.parse_args()
    r = a.length_m / (2 * math.pi)
    n = 4000
    rows = ["# x_m,y_m,w_tr_right_m,w_tr_left_m"]
    for i in range(n):
        t = 2 * math.pi * i / n
        rows.append(f"{r * math.cos(t):.4f},{r * math.sin(t):.4f},5,5")
    with driftlab.Client(a.server) as c:
        job = c.submit_plan(("circle", "\n".join(rows) + "\n"), ds_m=a.ds_m)
        print(f"{job.name}: a {a.length_m:.0f} m circle at ds_m {a.ds_m} "
              f"({a.length_m / a.ds_m:.0f} nodes)")
        times, texts = [], []
        start = time.monotonic()
        try:
            for e in c.watch(job, timeout_s=a.seconds):
                if e.job is None:
                    continue
                if str(e.job.state).upper().endswith("RUNNING") or times:
                    times.append(time.monotonic())
                    texts.append(e.job.progress_text)
        except TimeoutError:
            pass
        c.cancel(job)
    gaps = [b - x for x, b in zip(times, times[1:])]
    if not gaps:
        print("fewer than two progress events")
        return 1
    k = max(range(len(gaps)), key=gaps.__getitem__)
    gaps_sorted = sorted(gaps)
    print(f"{len(times)} job events in {times[-1] - times[0]:.1f} s "
          f"(watched {time.monotonic() - start:.0f} s): largest gap {gaps[k]:.2f} s, "
          f"median {gaps_sorted[len(gaps) // 2]:.2f} s")
    print(f"  before the largest gap: {texts[k]!r}\n  after it: {texts[k + 1]!r}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
