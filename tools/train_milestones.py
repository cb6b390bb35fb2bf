#!/usr/bin/python3
"""Time-to-lap milestones of a `driftlabd train --out DIR` run, from DIR/metrics.jsonl.

    /usr/bin/python3 tools/train_milestones.py DIR [DIR...] [--ratio 1.12]

For each run: the first deterministic evaluation lap without collision, and the first one under
--ratio x the plan's lap time (from DIR/summary.json, or --plan-lap-time), each with the episode,
env steps and wall time of the training loop, and the run's env steps/s once warm (one SAC update
per step after the warm-up); then, over the runs,
the median and range of each milestone's wall time. Wall times restart at a --resume.
"""
import argparse
import json
import os
import statistics
import sys


def milestones(run_dir, ratio, plan_lap_time, warmup):
    if plan_lap_time is None:
        with open(os.path.join(run_dir, "summary.json")) as f:
            plan_lap_time = json.load(f)["plan_lap_time_s"]
    first = under = None
    last = warm = None
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        for line in f:
            rec = json.loads(line)
            if rec.get("type") == "episode":
                last = rec
                if warm is None and rec["env_steps"] >= warmup:
                    warm = rec
            if rec.get("type") != "evaluation" or "eval_lap_time_s" not in rec:
                continue
            m = {"episode": rec["step"], "wall_time_s": rec["wall_time_s"],
                 "env_steps": rec.get("eval_env_steps"), "lap_time_s": rec["eval_lap_time_s"],
                 "ratio": rec["eval_lap_time_s"] / plan_lap_time}
            if first is None:
                first = m
            if under is None and m["ratio"] < ratio:
                under = m
    rate = None
    if warm and last and last["wall_time_s"] > warm["wall_time_s"]:
        rate = (last["env_steps"] - warm["env_steps"]) / (last["wall_time_s"] - warm["wall_time_s"])
    return {"run": run_dir, "plan_lap_time_s": plan_lap_time, "first_lap": first,
            "first_under_ratio": under, "env_steps_per_s": rate,
            "episodes": last["step"] + 1 if last else 0,
            "wall_time_s": last["wall_time_s"] if last else 0}


def fmt(m):
    if m is None:
        return "none"
    steps = "?" if m["env_steps"] is None else "%d" % m["env_steps"]
    return "after episode %d, %s env steps, %.0f s: %.3f s (%.3f x plan)" % (
        m["episode"], steps, m["wall_time_s"], m["lap_time_s"], m["ratio"])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--ratio", type=float, default=1.12)
    ap.add_argument("--plan-lap-time", type=float, default=None)
    ap.add_argument("--warmup", type=int, default=2000,
                    help="env steps/s is measured after this many steps (random actions, no "
                         "updates; default 2000, the trainer's)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    results = []
    for run in args.runs:
        try:
            results.append(milestones(run, args.ratio, args.plan_lap_time, args.warmup))
        except (OSError, ValueError, KeyError) as e:
            sys.exit(f"train_milestones.py: {run}: {e}")
    if args.json:
        print(json.dumps(results, indent=1))
        return
    for r in results:
        rate = "?" if r["env_steps_per_s"] is None else "%.0f" % r["env_steps_per_s"]
        print(f"{r['run']}: {r['episodes']} episodes in {r['wall_time_s']:.0f} s, {rate} env steps/s")
        print(f"  first evaluation lap: {fmt(r['first_lap'])}")
        print(f"  first under {args.ratio} x plan: {fmt(r['first_under_ratio'])}")
    for key, name in (("first_lap", "first evaluation lap"),
                      ("first_under_ratio", f"first under {args.ratio} x plan")):
        times = [r[key]["wall_time_s"] for r in results if r[key]]
        if times:
            print(f"{name}: median {statistics.median(times):.0f} s, range "
                  f"{min(times):.0f}-{max(times):.0f} s ({len(times)} of {len(results)} runs)")
        else:
            print(f"{name}: none of {len(results)} runs")


if __name__ == "__main__":
    main()
