"""Steps per second of OMRPathFollow-v0 through ``gym.make``, beside Pendulum-v1 in the same run.

    python benchmarks/env_step.py [--steps 20000] [--repeats 7]

Each repeat times ``--steps`` steps of each env back to back (interleaved, so both see the
same machine load); the figures are medians over repeats and the ratio is the median of the
per-repeat ratios.  The project's floor: the paper preset (the nominal robot) runs at least
as many steps per second as Pendulum-v1 (ratio >= 1.0).  The perturbed step
(``perturbation="realistic"``) is timed beside it, for its cost; it has no floor.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int


def steps_per_second(env: gym.Env, action: np.ndarray, steps: int) -> float:
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=20000, help="steps per env and repeat (default: 20000)")
    parser.add_argument("--repeats", type=positive_int, default=7, help="interleaved repeats (default: 7)")
    args = parser.parse_args()

    cases = {
        "Pendulum-v1": (gym.make("Pendulum-v1"), np.array([0.5], dtype=np.float32)),
        "OMRPathFollow-v0 (paper preset, clip)": (gym.make("OMRPathFollow-v0"), np.array([0.2], dtype=np.float32)),
        "OMRPathFollow-v0 (scale)": (
            gym.make("OMRPathFollow-v0", saturation="scale"),
            np.array([0.2], dtype=np.float32),
        ),
        "OMRPathFollow-v0 (realistic perturbation)": (
            gym.make("OMRPathFollow-v0", perturbation="realistic"),
            np.array([0.2], dtype=np.float32),
        ),
    }
    rates: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeats):
        for name, (env, action) in cases.items():
            rates[name].append(steps_per_second(env, action, args.steps))

    base = rates["Pendulum-v1"]
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"{'env':42s} {'steps/s (median)':>18s} {'ratio to Pendulum-v1':>22s}")
    for name, values in rates.items():
        ratio = statistics.median(v / b for v, b in zip(values, base, strict=True))
        print(f"{name:42s} {statistics.median(values):18,.0f} {ratio:22.2f}")


if __name__ == "__main__":
    main()
