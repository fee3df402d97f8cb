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
import functools
import platform

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int
from harness.timing import interleaved, medians, steps_per_second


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
    measures = {name: functools.partial(steps_per_second, env, a, args.steps) for name, (env, a) in cases.items()}
    rates = interleaved(measures, args.repeats)

    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"{'env':42s} {'steps/s (median)':>18s} {'ratio to Pendulum-v1':>22s}")
    for name, (rate, ratio) in medians(rates, "Pendulum-v1").items():
        print(f"{name:42s} {rate:18,.0f} {ratio:22.2f}")


if __name__ == "__main__":
    main()
