#!/usr/bin/python3
"""A scripted controller (pure pursuit on the reference points in the observation, speed from
e_v) that drives a lap from Python. No learning, no simulator code: only the observation.

    ./driftlab serve &
    /usr/bin/python3 client/python/examples/scripted_lap.py [--server HOST:PORT] [--track senato]
        [--surface gravel] [--plan PLAN]
"""
import argparse
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from driftlab import Client, RemoteEnv, connection  # noqa: E402

WHEELBASE_M = 2.8
FULL_LOCK_RAD = math.radians(30.0)


def act(obs, names, speed_mps, low, high):
    """Pure pursuit to the reference point about 0.55 s ahead (at least 6 m), yaw-rate damping,
    a pull back to the reference path at low speed, and a throttle that holds the reference speed
    (e_v is speed minus reference speed)."""
    o = dict(zip(names, obs))
    lookahead_m = max(6.0, 0.55 * speed_mps)
    k = int(np.clip(round(lookahead_m / 3.0), 1, 10))  # Points are 3 m apart.
    x, y = o[f"x_ref_{k}_m"], o[f"y_ref_{k}_m"]
    alpha = math.atan2(y, x)
    steer_rad = math.atan2(2.0 * WHEELBASE_M * math.sin(alpha), max(math.hypot(x, y), 1.0))
    steer_rad -= 0.1 * o["de_psi_radps"]
    # Pure pursuit cuts into a corner as it enters it; on senato's narrow left-hander (s = 220 m,
    # 0.1 m to spare on the centreline) that alone leaves the track. 0.15 rad per m of lateral
    # offset, damped by its rate (without, the car weaves on gravel), faded out between 6 and
    # 10 m of look-ahead (11 to 18 m/s): at speed pure pursuit's own gain on the offset falls as
    # 1 / look-ahead², and a fixed one makes the car weave.
    fade = float(np.clip((10.0 - lookahead_m) / 4.0, 0.0, 1.0))
    steer_rad -= 0.15 * fade * (o["e_y_m"] + 0.6 * o["de_y_mps"])
    # Feed-forward from the reference speed (the powertrain's steady speeds: ~17 m/s at 0.6,
    # ~30 m/s at 0.8), then 0.25 per m/s of error, as the C++ ClassicalController does. A
    # feed-forward on the car's own speed cancels most of the error term: the car then ran 3 m/s
    # over the reference into vendrell's corner at 200 m, spun and left the track at 233 m.
    v_ref_mps = speed_mps - o["e_v_mps"]
    throttle = 0.35 + 0.015 * v_ref_mps - 0.25 * o["e_v_mps"]
    return np.clip([steer_rad / FULL_LOCK_RAD, throttle], low, high)


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    connection.add_arguments(p)  # --server, --ca, --token-file, ... (or DRIFTLAB_* variables)
    p.add_argument("--track", default="senato")
    p.add_argument("--plan", default=None,
                   help='a stored plan as reference, "plans/7" or 7 (default: the centreline)')
    p.add_argument("--surface", default=None,
                   help="tarmac (default), gravel or snow; a --plan must be made on it")
    a = p.parse_args()
    # The classical env: throttle in [0, 1], so the controller can slow down for corners.
    env = RemoteEnv(Client(**connection.client_arguments(a)), track=a.track, reference_plan=a.plan,
                    classical_env=True, surface=a.surface)
    obs, _ = env.reset(seed=1)
    names = env.observation_space.names if hasattr(env.observation_space, "names") else \
        [f"o{i}" for i in range(38)]
    low, high = env.action_space.low, env.action_space.high
    steps, speed = 0, 0.0
    while True:
        obs, reward, terminated, truncated, info = env.step(act(obs, names, speed, low, high))
        speed = info["speed_mps"]
        steps += 1
        if terminated or truncated:
            break
    print(f"{info['end_reason']} after {steps} steps, {info['progress_m']:.1f} m of "
          f"{env.track_length_m:.1f} m" +
          (f", lap time {info['lap_time_s']:.2f} s (reference {env.reference_lap_time_s:.2f} s)"
           if info["end_reason"] == "goal" else ""))
    env.close()
    return 0 if info["end_reason"] == "goal" else 1


if __name__ == "__main__":
    sys.exit(main())
