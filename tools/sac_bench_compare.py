#!/usr/bin/python3
"""The SAC update in C++ (BM_SacUpdate) against the Python PyTorch reference, in one run.

    ./driftlab build && /usr/bin/python3 tools/sac_bench_compare.py [--rounds 3] [--seconds 3]

Runs build/bin/driftlab_bench's BM_SacUpdate (update_threads 1 and 2, one OpenBLAS thread) and
tools/sac_update_reference.py at every thread setting (torch intra-op x OpenBLAS threads, 1 or 2
each), alternating them for --rounds rounds so that both see the same machine and the same
OpenBLAS kernels (the bench's, passed on as OPENBLAS_CORETYPE), and prints the median updates/s
of each and the ratio of the C++ update to Python's best setting. Needs python3-torch.
"""
import argparse
import json
import os
import statistics
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PY_SETTINGS = [(1, 1), (1, 2), (2, 1), (2, 2)]
CPP_SETTINGS = [1, 2]


def cpp_rates(bench, seconds):
    out = subprocess.run(
        [bench, "--benchmark_filter=^BM_SacUpdate/update_threads:[12]/blas_threads:1/",
         f"--benchmark_min_time={seconds}", "--benchmark_format=json"],
        check=True, capture_output=True, text=True).stdout
    rates, core = {}, ""
    for b in json.loads(out)["benchmarks"]:
        threads = int(b["name"].split("update_threads:")[1].split("/")[0])
        rates[threads] = b["items_per_second"]
        label = b.get("label", "")
        if label.startswith("OpenBLAS "):
            core = label[len("OpenBLAS "):]
    return rates, core


def py_rate(threads, blas, seconds, core):
    env = dict(os.environ)
    if core:
        env["OPENBLAS_CORETYPE"] = core  # The kernels the C++ bench ran with: the same BLAS.
    out = subprocess.run(
        ["/usr/bin/python3", os.path.join(ROOT, "tools", "sac_update_reference.py"),
         "--threads", str(threads), "--blas-threads", str(blas), "--seconds", str(seconds)],
        check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out)["updates_per_s"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--bench", default=os.path.join(ROOT, "build", "bin", "driftlab_bench"))
    args = ap.parse_args()
    if not os.access(args.bench, os.X_OK):
        sys.exit(f"sac_bench_compare.py: {args.bench} not found: run ./driftlab build first")
    probe = subprocess.run(["/usr/bin/python3", "-c", "import torch"], capture_output=True)
    if probe.returncode != 0:
        sys.exit("sac_bench_compare.py: the Python reference needs PyTorch for Debian's "
                 "interpreter: apt-get install python3-torch")
    cpp = {t: [] for t in CPP_SETTINGS}
    py = {s: [] for s in PY_SETTINGS}
    core = ""
    for r in range(args.rounds):
        rates, core = cpp_rates(args.bench, args.seconds)
        for t, rate in rates.items():
            cpp[t].append(rate)
        for s in PY_SETTINGS:
            py[s].append(py_rate(*s, args.seconds, core))
        print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    med = statistics.median
    print(f"OpenBLAS kernels: {core or 'not OpenBLAS'} (both sides)")
    print("| implementation | threads | updates/s (median of %d; range) |" % args.rounds)
    print("|---|---|---|")
    for s in PY_SETTINGS:
        print(f"| Python PyTorch | torch {s[0]}, OpenBLAS {s[1]} | {med(py[s]):.0f} "
              f"({min(py[s]):.0f}-{max(py[s]):.0f}) |")
    for t in CPP_SETTINGS:
        print(f"| driftlab C++ | update_threads {t}, OpenBLAS 1 | {med(cpp[t]):.0f} "
              f"({min(cpp[t]):.0f}-{max(cpp[t]):.0f}) |")
    best = max(PY_SETTINGS, key=lambda s: med(py[s]))
    for t in CPP_SETTINGS:
        print(f"ratio, C++ update_threads {t} / Python best (torch {best[0]}, OpenBLAS {best[1]}): "
              f"{med(cpp[t]) / med(py[best]):.2f}x")


if __name__ == "__main__":
    main()
