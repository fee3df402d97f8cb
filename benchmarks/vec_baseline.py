"""Where the time of ``benchmarks/vector_env.py``'s baseline goes: SB3's DummyVecEnv per sub-env step.

    python benchmarks/vec_baseline.py [--num-envs 256] [--steps 100] [--repeats 5]

DummyVecEnv steps each single env (``gym.make("OMRPathFollow-v0")``, the paper preset),
keeps its outputs in buffers and returns ``deepcopy`` of the N info dicts.  In each repeat
this script times, back to back on the same N envs and random actions in [0, 0.4] m/s:
DummyVecEnv's ``step``; the N single envs stepped in a plain loop; and ``copy.deepcopy``
of the N infos the loop returned.  It prints each per sub-env step (medians over repeats)
and its share of DummyVecEnv's time: how much a faster single step can move the batched
env's ratio to DummyVecEnv (the floors of docs/benchmarks.md pull against each other by
the single step's share, not by all of it).
"""

from __future__ import annotations

import argparse
import copy
import platform
import statistics
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=positive_int, default=256, help="sub-envs N (default: 256)")
    parser.add_argument("--steps", type=positive_int, default=100, help="steps per repeat (default: 100)")
    parser.add_argument("--repeats", type=positive_int, default=5, help="repeats (default: 5)")
    args = parser.parse_args()
    n = args.num_envs

    vec = DummyVecEnv([lambda: gym.make("OMRPathFollow-v0") for _ in range(n)])
    vec.seed(0)
    vec.reset()
    loose = [gym.make("OMRPathFollow-v0") for _ in range(n)]
    for i, env in enumerate(loose):
        env.reset(seed=i)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"DummyVecEnv.step": [], "the single steps": [], "deepcopy of the infos": []}
    for _ in range(args.repeats):
        actions = rng.uniform(0.0, 0.4, size=(args.steps, n, 1)).astype(np.float32)
        start = time.perf_counter()
        for a in actions:
            vec.step(a)
        times["DummyVecEnv.step"].append(time.perf_counter() - start)
        stepping = copying = 0.0
        for a in actions:
            start = time.perf_counter()
            infos = []
            for env, action in zip(loose, a, strict=True):
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    env.reset()
                infos.append(info)
            middle = time.perf_counter()
            copy.deepcopy(infos)
            copying += time.perf_counter() - middle
            stepping += middle - start
        times["the single steps"].append(stepping)
        times["deepcopy of the infos"].append(copying)

    per_step = {name: statistics.median(v) / (args.steps * n) * 1e6 for name, v in times.items()}
    whole = per_step["DummyVecEnv.step"]
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, N = {n}")
    print(f"{'per sub-env step':28s} {'us (median)':>12s} {'share of DummyVecEnv':>22s}")
    for name, us in per_step.items():
        print(f"{name:28s} {us:12.2f} {us / whole:22.2f}")
    rest = whole - per_step["the single steps"] - per_step["deepcopy of the infos"]
    print(f"{'DummyVecEnv own (the rest)':28s} {rest:12.2f} {rest / whole:22.2f}")


if __name__ == "__main__":
    main()
