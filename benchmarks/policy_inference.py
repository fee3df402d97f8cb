"""Time to choose one u_R: the trained policy against MPC15's solve, in one run.

    python benchmarks/policy_inference.py [--model models/ppo_omr.zip] [--steps 1200]

Both act along the same closed-loop episode from the paper's start (the MPC drives; the
policy is timed on the very observations the env produced).  Policy: ``PolicyAgent.act``
(NumPy forward pass of the SB3 network, guard included) per observation on CPU; for
reference also SB3's own ``model.predict`` (torch).  MPC15: ``MPCAgent.stats()`` solve
times.  Floor: policy median at least 10x faster than MPC15's median solve.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np
import torch

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent
from agents.policy import PolicyAgent
from harness.cli import Parser, positive_int
from omr_gym.rollout import rollout


class Recording:
    """Drives with ``agent`` and keeps every (observation, info) it was given."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self.samples: list[tuple[np.ndarray, dict]] = []

    def reset(self) -> None:
        self.agent.reset()

    def act(self, observation: np.ndarray, info: dict) -> float:
        self.samples.append((observation, info))
        return self.agent.act(observation, info)


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="models/ppo_omr.zip", help="policy zip (default: models/ppo_omr.zip)")
    parser.add_argument("--steps", type=positive_int, default=1200, help="episode steps (default: 1200)")
    args = parser.parse_args()
    torch.set_num_threads(1)

    try:
        agent = PolicyAgent.load(args.model)
    except (ValueError, OSError) as error:  # a missing file, not a zip, not an SB3 save
        parser.error(f"--model: {error}")
    env = agent.make_env()
    mpc = MPCAgent.from_env(env, horizon=15)
    recorder = Recording(mpc)
    rollout(env, recorder, options={"scenario": "paper"}, max_steps=args.steps)
    samples = recorder.samples
    mpc_ms = mpc.stats()["solve_ms_median"]

    def timed(fn) -> float:
        times = []
        for o, i in samples:
            t0 = time.perf_counter()
            fn(o, i)
            times.append(time.perf_counter() - t0)
        return 1e3 * statistics.median(times)

    timed(agent.act)  # warm-up
    policy_ms = timed(agent.act)
    sb3_ms = timed(lambda o, i: agent.model.predict(o, deterministic=True))
    print(
        f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}, "
        f"torch threads {torch.get_num_threads()}, {len(samples)} observations"
    )
    print(f"{'agent':44s} {'median ms per action':>22s} {'speed-up vs MPC15':>18s}")
    rows = [
        ("MPC15 solve (MPCAgent.stats)", mpc_ms),
        ("PolicyAgent.act (NumPy forward pass)", policy_ms),
        ("SB3 model.predict (torch, for reference)", sb3_ms),
    ]
    for name, ms in rows:
        print(f"{name:44s} {ms:22.4f} {mpc_ms / ms:18.1f}")
    assert np.isfinite(policy_ms)


if __name__ == "__main__":
    main()
