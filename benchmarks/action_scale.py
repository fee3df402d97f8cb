"""Episode cost of untrained SB3 PPO policies under the physical and the unit action scale.

    python benchmarks/action_scale.py [--seeds 3]

A fresh Gaussian policy has mean 0.  Its deterministic action on ``Box(0, u_max)`` is
u_R = 0, where the robot stands still; on ``action_scale="unit"`` it is u_max / 2 = u_ref.
Each policy drives one episode from the paper's start (clip saturation, 1200 steps); the
constant u_ref is the reference.  See docs/environment.md, "Action".
"""

from __future__ import annotations

import argparse
import statistics
import warnings

import gymnasium as gym
import torch
from stable_baselines3 import PPO

import omr_gym  # noqa: F401  (registers the env)
from agents.constant import ConstantSpeedAgent
from harness.cli import Parser, positive_int
from omr_gym.observation import speed_from_action
from omr_gym.rollout import rollout


class Deterministic:
    """An SB3 model's deterministic action, as u_R in m/s."""

    def __init__(self, model: PPO, env: gym.Env) -> None:
        self.model, self.config, self.space = model, env.unwrapped.config, env.action_space

    def reset(self) -> None:
        pass

    def act(self, observation, info) -> float:
        a = float(self.model.predict(observation, deterministic=True)[0][0])
        a = min(max(a, float(self.space.low[0])), float(self.space.high[0]))
        return float(speed_from_action(self.config, a))


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=3, help="untrained policies per scale (default: 3)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")  # the env's stand-still warning is the point here
    reference = rollout(gym.make("OMRPathFollow-v0"), ConstantSpeedAgent(0.2), options={"scenario": "paper"}).cost
    print(f"constant u_ref = 0.2 m/s: episode cost {reference:.3f}")
    for scale in ("physical", "unit"):
        costs = []
        for seed in range(args.seeds):
            env = gym.make("OMRPathFollow-v0", action_scale=scale)
            model = PPO("MlpPolicy", env, seed=seed, device="cpu")
            costs.append(rollout(env, Deterministic(model, env), options={"scenario": "paper"}).cost)
        median = statistics.median(costs)
        print(
            f"untrained PPO, action_scale={scale!r:11s}: median episode cost {median:8.3f} "
            f"({median / reference:.2f} x constant u_ref) over {args.seeds} seeds"
        )


if __name__ == "__main__":
    main()
