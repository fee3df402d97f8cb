"""Env-steps per second of the batched env against SB3's DummyVecEnv over single envs.

    python benchmarks/vector_env.py [--num-envs 256] [--steps 200] [--repeats 5] [--perturbation realistic]

Both run the paper preset (figure eight, clip saturation) with the same random actions in
[0, 0.4] m/s, interleaved in each repeat so that both see the same machine load.  An
env-step is one sub-env advancing one sampling period, so a batched step of N envs counts N.
Figures are medians over repeats; the ratio is the median of the per-repeat ratios.
Floor: ratio >= 60 at N = 256 (aim: 100).
"""

from __future__ import annotations

import argparse
import platform
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int
from harness.timing import medians
from omr_gym.perturbation import PerturbationPreset
from omr_gym.sb3 import SB3VecEnv


def rate(step, actions: np.ndarray) -> float:
    start = time.perf_counter()
    for a in actions:
        step(a)
    return actions.shape[0] * actions.shape[1] / (time.perf_counter() - start)


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=positive_int, default=256, help="sub-envs N (default: 256)")
    parser.add_argument("--steps", type=positive_int, default=200, help="batched steps per repeat (default: 200)")
    parser.add_argument("--repeats", type=positive_int, default=5, help="interleaved repeats (default: 5)")
    parser.add_argument("--observation", default="errors", help="observation variant (default: errors)")
    parser.add_argument(
        "--perturbation",
        default=None,
        choices=[p.value for p in PerturbationPreset],
        help="a perturbation preset for both envs (default: the paper's robot)",
    )
    args = parser.parse_args()
    n = args.num_envs
    kwargs = {"observation": args.observation}
    if args.perturbation is not None:
        kwargs["perturbation"] = args.perturbation

    batched = gym.make_vec(
        "OMRPathFollow-v0", num_envs=n, vectorization_mode="vector_entry_point", autoreset_mode="same-step", **kwargs
    )
    adapter = SB3VecEnv(
        gym.make_vec("OMRPathFollow-v0", num_envs=n, vectorization_mode="vector_entry_point", **kwargs).unwrapped
    )
    dummy = DummyVecEnv([lambda: gym.make("OMRPathFollow-v0", **kwargs)] * n)
    batched.reset(seed=0)
    adapter.seed(0)
    adapter.reset()
    dummy.seed(0)
    dummy.reset()
    rng = np.random.default_rng(0)
    cases = {
        "OMRPathFollowVectorEnv (gymnasium API)": lambda a: batched.step(a),
        "SB3VecEnv over it (SB3 API)": lambda a: adapter.step(a),
        "DummyVecEnv over single envs": lambda a: dummy.step(a),
    }
    rates: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(args.repeats):
        actions = rng.uniform(0.0, 0.4, size=(args.steps, n, 1)).astype(np.float32)
        for name, step in cases.items():
            rates[name].append(rate(step, actions))

    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"N = {n}, observation = {args.observation}, perturbation = {args.perturbation}"
    )
    print(f"{'env':40s} {'env-steps/s (median)':>22s} {'ratio to DummyVecEnv':>22s}")
    for name, (median, ratio) in medians(rates, "DummyVecEnv over single envs").items():
        print(f"{name:40s} {median:22,.0f} {ratio:22.1f}")


if __name__ == "__main__":
    main()
