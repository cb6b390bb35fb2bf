#!/usr/bin/python3
"""The SAC update of trainer/sac.cc in Python PyTorch: the reference its speed is measured against.

Same algorithm (tanh-squashed Gaussian actor, twin critics with Polyak-averaged targets, automatic
entropy tuning, the actor and alpha every 5th critic update), same shapes (batch 128, observation
38, action 2, 256-256 networks), float32, Adam, written the way a PyTorch user writes it
(CleanRL's sac_continuous_action.py). Run with Debian's interpreter and python3-torch:

    /usr/bin/python3 tools/sac_update_reference.py --threads 1 --seconds 3

prints one JSON line: {"threads": 1, "blas_threads": 1, "updates_per_s": ..., "updates": ...,
"seconds": ...}.
tools/sac_bench_compare.py runs it beside build/bin/driftlab_bench and prints the ratio.
"""
import argparse
import ctypes
import json
import math
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

OBS, ACT, HIDDEN, BATCH = 38, 2, 256, 128
GAMMA, TAU, ACTOR_EVERY = 0.995, 0.005, 5
LOW = torch.tensor([-0.8, 0.6])
HIGH = torch.tensor([0.8, 1.0])


def mlp(inputs, outputs):
    return nn.Sequential(nn.Linear(inputs, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN),
                         nn.ReLU(), nn.Linear(HIDDEN, outputs))


class Critic(nn.Module):
    def __init__(self):
        super().__init__()
        self.q = mlp(OBS + ACT, 1)

    def forward(self, obs, act):
        return self.q(torch.cat([obs, act], -1)).squeeze(-1)


class Actor(nn.Module):
    def __init__(self):
        super().__init__()
        self.trunk = mlp(OBS, 2 * ACT)
        self.register_buffer("scale", (HIGH - LOW) / 2)
        self.register_buffer("offset", (HIGH + LOW) / 2)

    def sample(self, obs):
        out = self.trunk(obs)
        mean, raw = out[:, :ACT], torch.tanh(out[:, ACT:])
        log_std = -5.0 + 0.5 * (2.0 - -5.0) * (raw + 1.0)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        z = (u - mean) / std
        log_det = 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))
        logp = (-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi) - log_det
                - self.scale.log()).sum(-1)
        return self.offset + self.scale * torch.tanh(u), logp


class Sac:
    def __init__(self):
        self.actor = Actor()
        self.q1, self.q2 = Critic(), Critic()
        self.q1_t, self.q2_t = Critic(), Critic()
        self.q1_t.load_state_dict(self.q1.state_dict())
        self.q2_t.load_state_dict(self.q2.state_dict())
        self.log_alpha = torch.tensor([math.log(0.2)], requires_grad=True)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=1e-4)
        self.critic_opt = torch.optim.Adam(list(self.q1.parameters()) + list(self.q2.parameters()),
                                           lr=1e-3)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=1e-4)
        self.updates = 0

    def update(self, obs, act, reward, next_obs, terminated):
        alpha = self.log_alpha.exp().item()
        with torch.no_grad():
            next_act, next_logp = self.actor.sample(next_obs)
            q_next = torch.min(self.q1_t(next_obs, next_act),
                               self.q2_t(next_obs, next_act)) - alpha * next_logp
            target = reward + GAMMA * (1.0 - terminated) * q_next
        q1, q2 = self.q1(obs, act), self.q2(obs, act)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.critic_opt.zero_grad()
        critic_loss.backward()
        self.critic_opt.step()
        self.updates += 1
        info = [critic_loss.item(), q1.mean().item()]
        if self.updates % ACTOR_EVERY == 0:
            pi, logp = self.actor.sample(obs)
            actor_loss = (alpha * logp - torch.min(self.q1(obs, pi), self.q2(obs, pi))).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            alpha_loss = -(self.log_alpha * (logp.detach() - ACT)).mean()
            self.alpha_opt.zero_grad()
            alpha_loss.backward()
            self.alpha_opt.step()
            info.append(actor_loss.item())
        with torch.no_grad():
            for t, s in ((self.q1_t, self.q1), (self.q2_t, self.q2)):
                for tp, sp in zip(t.parameters(), s.parameters()):
                    tp.mul_(1.0 - TAU).add_(sp, alpha=TAU)
        return info


def set_blas_threads(n):
    """OpenBLAS's own pool, as trainer/sac.cc sets it (one thread unless told)."""
    try:
        ctypes.CDLL("libblas.so.3").openblas_set_num_threads(n)
        return True
    except (OSError, AttributeError):
        return False


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    ap.add_argument("--blas-threads", type=int, default=0,
                    help="OpenBLAS threads (default: as --threads)")
    ap.add_argument("--seconds", type=float, default=3.0, help="time to measure (default 3)")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    blas = args.blas_threads or args.threads
    if args.threads < 1 or blas < 1 or args.seconds <= 0:
        sys.exit("sac_update_reference.py: --threads and --blas-threads must be >= 1, --seconds > 0")
    torch.manual_seed(args.seed)
    torch.set_num_threads(args.threads)
    set_blas_threads(blas)
    sac = Sac()
    n = 10000
    buffer = dict(obs=torch.rand(n, OBS) * 2 - 1, act=LOW + (HIGH - LOW) * torch.rand(n, ACT),
                  reward=torch.rand(n) * 2 - 1, next_obs=torch.rand(n, OBS) * 2 - 1,
                  terminated=(torch.arange(n) % 100 == 0).float())

    def batch():
        i = torch.randint(0, n, (BATCH,))
        return [buffer[k][i] for k in ("obs", "act", "reward", "next_obs", "terminated")]

    for _ in range(50):  # Warm-up, as Google Benchmark's first iterations.
        sac.update(*batch())
    done, start = 0, time.perf_counter()
    while time.perf_counter() - start < args.seconds:
        sac.update(*batch())
        done += 1
    elapsed = time.perf_counter() - start
    print(json.dumps({"threads": args.threads, "blas_threads": blas, "updates_per_s": done / elapsed, "updates": done,
                      "seconds": elapsed}))


if __name__ == "__main__":
    main()
