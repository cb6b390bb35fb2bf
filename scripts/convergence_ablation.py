#!/usr/bin/python3
"""Convergence ablation: train variants of a preset over seeds and surfaces at one env-step
budget, evaluate each run's best and final policy on the randomised plant, and tabulate.

Every run is `driftlabd train` then two `driftlabd evaluate --json` (10 laps, +-10 % plant), in
its own folder OUT/VARIANT/SURFACE/seed-N, so that the study resumes after any stop: a finished
run is skipped, an interrupted one continues from its checkpoint. Runs are interleaved (seed-major)
on `--jobs` processes, so that every variant sees the same machine load.

  /usr/bin/python3 scripts/convergence_ablation.py --out runs/ablation \\
      --variant tuned=mlt-tgrl-tuned --variant no-ff=mlt-tgrl-tuned:steer_feedforward=0 \\
      --variant paper=mlt-tgrl --seeds 1-5 --surfaces gravel,tarmac --steps 150000

Writes OUT/runs.csv (one row per run and checkpoint) and OUT/report.md (per variant and surface:
seeds, laps completed of 10 per seed, best and mean lap against the plan, max sideslip, where the
failed laps ended). docs/trainer.md, "Convergence", gives the tables this printed.
"""
import argparse
import csv
import json
import os
import statistics
import subprocess
import sys
import threading
import time


def parse_seeds(text):
    out = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        elif part:
            out.append(int(part))
    return out


def parse_variant(text):
    name, _, rest = text.partition("=")
    preset, _, settings = rest.partition(":")
    if not name or not preset:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: give NAME=PRESET[:SETTINGS]")
    return {"name": name, "preset": preset, "settings": settings}


def run_one(args, variant, surface, seed, log):
    d = os.path.join(args.out, variant["name"], surface, f"seed-{seed}")
    os.makedirs(d, exist_ok=True)
    done = os.path.join(d, "eval_final.json")
    if os.path.exists(done):
        return
    summary = os.path.join(d, "summary.json")
    trained = False
    if os.path.exists(summary):
        with open(summary) as f:
            trained = json.load(f).get("budget_spent", False)
    if not trained:
        cmd = [args.driftlabd, "train", "--preset", variant["preset"], "--track", args.track,
               "--surface", surface, "--max-env-steps", str(args.steps), "--seed", str(seed),
               "--out", d, "--quiet", "--update-threads", str(args.update_threads)]
        if variant["settings"]:
            cmd += ["--settings", variant["settings"]]
        if os.path.exists(os.path.join(d, "checkpoint", "trainer.txt")):
            cmd.append("--resume")
        t0 = time.time()
        with open(os.path.join(d, "train.log"), "w") as lf:
            rc = subprocess.call(["nice", "-n", "5"] + cmd, stdout=lf, stderr=subprocess.STDOUT)
        log(f"{variant['name']} {surface} seed {seed}: trained rc={rc} in {time.time() - t0:.0f} s")
        if rc != 0:
            return
    for which in ("best", "final"):
        cmd = [args.driftlabd, "evaluate", "--policy", d, "--checkpoint", which, "--track",
               args.track, "--surface", surface, "--laps", str(args.laps), "--randomisation",
               str(args.randomisation), "--json"]
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            log(f"{variant['name']} {surface} seed {seed}: evaluate {which} failed: {out.stderr}")
            return
        with open(os.path.join(d, f"eval_{which}.json.tmp"), "w") as f:
            f.write(out.stdout)
        os.replace(os.path.join(d, f"eval_{which}.json.tmp"), os.path.join(d, f"eval_{which}.json"))


def collect(args, variants, surfaces, seeds):
    rows = []
    for v in variants:
        for surface in surfaces:
            for seed in seeds:
                d = os.path.join(args.out, v["name"], surface, f"seed-{seed}")
                try:
                    with open(os.path.join(d, "summary.json")) as f:
                        summ = json.load(f)
                except (OSError, ValueError):
                    continue
                # The stochastic policy: the share of the last 50 training episodes on the circuit
                # (random starts, sampled actions) that lapped.
                stochastic = ""
                try:
                    with open(os.path.join(d, "metrics.jsonl")) as f:
                        ends = [json.loads(l) for l in f if l.startswith('{"type":"episode"')]
                    circuit = [e for e in ends if e.get("stage") == 3][-50:]
                    if circuit:
                        stochastic = sum("lap_time_s" in e for e in circuit) / len(circuit)
                except (OSError, ValueError):
                    pass
                for which in ("best", "final"):
                    try:
                        with open(os.path.join(d, f"eval_{which}.json")) as f:
                            e = json.loads(f.read().strip().splitlines()[-1])
                    except (OSError, ValueError, IndexError):
                        continue
                    plan = e["reference_lap_time_s"]
                    done = e["completed"]
                    rows.append({
                        "variant": v["name"], "preset": v["preset"], "settings": v["settings"],
                        "surface": surface, "seed": seed, "checkpoint": which,
                        "env_steps": summ.get("env_steps"), "train_time_s": summ.get("train_time_s"),
                        "laps": e["laps"], "completed": done,
                        "best_ratio": e["lap_time_min_s"] / plan if done else "",
                        "mean_ratio": e["lap_time_avg_s"] / plan if done else "",
                        "sideslip_max_deg": e["sideslip_max_deg"],
                        "plan_lap_time_s": plan,
                        "end_progress_m": " ".join(f"{p:.0f}" for p in e.get("lap_end_progress_m", [])),
                        "end_reasons": " ".join(f"{k}:{n}" for k, n in e["end_reasons"].items()),
                        "stochastic_lap_rate": stochastic,
                        "best_eval_after_episode": (summ.get("best_evaluation") or {}).get("after_episode", ""),
                    })
    return rows


def report(rows, path):
    lines = ["| variant | surface | checkpoint | seeds | laps of 10, per seed | seeds >= 9/10 "
             "| best x plan | mean x plan | max sideslip deg | failed laps end at (m) "
             "| stochastic lap rate |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    keys = []
    for r in rows:
        k = (r["variant"], r["surface"], r["checkpoint"])
        if k not in keys:
            keys.append(k)
    for k in keys:
        rs = [r for r in rows if (r["variant"], r["surface"], r["checkpoint"]) == k]
        comp = [r["completed"] for r in rs]
        best = [r["best_ratio"] for r in rs if r["best_ratio"] != ""]
        mean = [r["mean_ratio"] for r in rs if r["mean_ratio"] != ""]
        ends = [float(p) for r in rs for p in r["end_progress_m"].split()]
        lap = max(ends) if ends else 0.0
        failed = sorted(e for e in ends if e < 0.98 * lap)
        shown = " ".join(f"{e:.0f}" for e in failed[:8]) + (" ..." if len(failed) > 8 else "")
        lines.append(
            f"| {k[0]} | {k[1]} | {k[2]} | {len(rs)} | {' '.join(str(c) for c in comp)} "
            f"| {sum(c >= 9 for c in comp)} | {min(best):.3f} | {statistics.mean(mean):.3f} "
            if best else
            f"| {k[0]} | {k[1]} | {k[2]} | {len(rs)} | {' '.join(str(c) for c in comp)} "
            f"| {sum(c >= 9 for c in comp)} | - | - ")
        rates = [r["stochastic_lap_rate"] for r in rs if r["stochastic_lap_rate"] != ""]
        rate = f"{statistics.mean(rates):.2f}" if rates else "-"
        lines[-1] += f"| {max(r['sideslip_max_deg'] for r in rs):.0f} | {shown or '-'} | {rate} |"
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    return "\n".join(lines)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--variant", action="append", type=parse_variant, required=True)
    p.add_argument("--seeds", default="1-5")
    p.add_argument("--surfaces", default="gravel,tarmac")
    p.add_argument("--track", default="senato")
    p.add_argument("--steps", type=int, default=150000)
    p.add_argument("--laps", type=int, default=10)
    p.add_argument("--randomisation", type=float, default=0.1)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--update-threads", type=int, default=1)
    p.add_argument("--driftlabd", default=os.path.join(os.path.dirname(__file__), "..", "build",
                                                        "bin", "driftlabd"))
    p.add_argument("--report-only", action="store_true")
    args = p.parse_args()
    seeds = parse_seeds(args.seeds)
    surfaces = [s for s in args.surfaces.split(",") if s]
    os.makedirs(args.out, exist_ok=True)
    lock = threading.Lock()

    def log(msg):
        with lock:
            print(time.strftime("%H:%M:%S"), msg, flush=True)

    if not args.report_only:
        todo = [(v, s, seed) for seed in seeds for s in surfaces for v in args.variant]
        it = iter(todo)

        def worker():
            while True:
                with lock:
                    item = next(it, None)
                if item is None:
                    return
                run_one(args, *item, log)

        threads = [threading.Thread(target=worker) for _ in range(args.jobs)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    rows = collect(args, args.variant, surfaces, seeds)
    if rows:
        with open(os.path.join(args.out, "runs.csv"), "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            w.writeheader()
            w.writerows(rows)
    print(report(rows, os.path.join(args.out, "report.md")))


if __name__ == "__main__":
    sys.exit(main())
