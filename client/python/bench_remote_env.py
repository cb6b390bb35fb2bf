#!/usr/bin/python3
"""Python client throughput against a running server (docs/benchmarks.md):
RemoteEnv.step calls/s (one env) and VectorRemoteEnv env-steps/s.

    ./driftlab serve &
    /usr/bin/python3 client/python/bench_remote_env.py [--server HOST:PORT] [--seconds 5]
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from driftlab import Client, RemoteEnv, VectorRemoteEnv  # noqa: E402


def rate(env, action, seconds):
    env.reset(seed=1)
    n, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        out = env.step(action)
        n += 1
        if np.ndim(out[2]) == 0 and (out[2] or out[3]):
            env.reset()
    return n / (time.perf_counter() - start)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--server", default=None)
    p.add_argument("--seconds", type=float, default=5.0)
    a = p.parse_args()
    client = Client(a.server)
    env = RemoteEnv(client, track="senato", classical_env=True)
    calls = rate(env, np.array([0.0, 0.3]), a.seconds)
    print(f"RemoteEnv.step (1 env): {calls:,.0f} calls/s")
    env.close()
    for n in (16, 64, 256):
        venv = VectorRemoteEnv(n, client, track="senato")
        r = rate(venv, np.tile([0.0, 0.65], (n, 1)), a.seconds)
        print(f"VectorRemoteEnv({n}).step: {r:,.0f} calls/s = {r * n:,.0f} env-steps/s")
        venv.close()


if __name__ == "__main__":
    main()
