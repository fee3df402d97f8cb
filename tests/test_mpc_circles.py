"""MPC15 on tight circles (3-5 cm radius) from the env's wide random starts: no solve fails.

On these circles (curvature 20-33 1/m) the residuals stay large while the robot approaches,
Gauss-Newton contracts by about 0.9 per iteration, and the SQP used to stop at its iteration
limit 7-28 times in the first 80 steps of each episode below (the safe speed answered them).
The exact Hessian of the Lagrangian after slow Gauss-Newton iterations, longer steps while
the merit keeps falling, and an iteration limit of 100 converge on every solve
(``agents.sqp.MPCSolver.solve``; docs/mpc.md, "Failures and inputs", has the sweep).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent

#: Steps per episode: every failure of the Gauss-Newton SQP on these starts came before step 80.
STEPS = 120
#: (radius in m, seeds of ``reset(seed=...)``): starts where the Gauss-Newton SQP failed.
STARTS = [(0.03, (2, 3, 4, 8)), (0.05, (2, 7))]


@pytest.mark.parametrize(("radius", "seeds"), STARTS, ids=[f"circle-{r * 100:g}cm" for r, _ in STARTS])
def test_mpc15_has_no_solver_failure_on_tight_circles_from_wide_starts(radius, seeds):
    env = gym.make("OMRPathFollow-v0", path=f"circle:{radius}")
    agent = MPCAgent.from_env(env, horizon=15)
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        agent.reset()
        for _ in range(STEPS):
            obs, _, terminated, truncated, info = env.step(np.array([agent.act(obs, info)], dtype=np.float32))
            assert not (terminated or truncated)
        stats = agent.stats()
        assert stats["steps"] == STEPS and stats["failures"] == 0, (radius, seed, stats)
        assert stats["exact_hessian_solves"] > 0  # the starts exercise the exact Hessian
        assert stats["iterations_max"] <= agent.settings.max_iter
