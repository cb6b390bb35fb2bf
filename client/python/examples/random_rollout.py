#!/usr/bin/python3
"""A random policy on a remote drift environment: one episode, then its return and end.

    ./driftlab serve &                       # in another terminal
    /usr/bin/python3 client/python/examples/random_rollout.py [--server HOST:PORT] [--track T]
        [--surface gravel]
"""
import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from driftlab import Client, RemoteEnv, connection  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    connection.add_arguments(p)  # --server, --ca, --token-file, ... (or DRIFTLAB_* variables)
    p.add_argument("--track", default="senato")
    p.add_argument("--surface", default=None, help="tarmac (default), gravel or snow")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args()
    env = RemoteEnv(Client(**connection.client_arguments(a)), track=a.track, surface=a.surface)
    env.action_space.seed(a.seed)
    obs, info = env.reset(seed=a.seed)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        steps += 1
        if terminated or truncated:
            break
    print(f"{steps} steps, return {total:.1f}, ended by {info['end_reason']} after "
          f"{info['progress_m']:.1f} m")
    env.close()


if __name__ == "__main__":
    main()
