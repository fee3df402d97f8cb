"""MPC15 on tight circles (3-5 cm radius) from the env's wide random starts: no solve fails.

On these circles (curvature 20-33 1/m) the residuals stay large while the robot approaches,
Gauss-Newton contracts by about 0.9 per iteration, and the SQP used to stop at its iteration
limit 7-28 times in the first 80 steps of each episode below (the safe speed answered them).
The exact Hessian of the Lagrangian after slow Gauss-Newton iterations, longer steps while
the merit keeps falling, and an iteration limit of 100 converge on every solve
(``agents.sqp.MPCSolver.solve``; docs/mpc.md, "Failures and inputs", has the sweep).
"""

from __future__ import annotations

import casadi as ca
import gymnasium as gym
import numpy as np
import pytest

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent, MPCSettings, horizon_expressions, reference_nlp
from agents.mpc_model import lagrangian_hessian, problem_for_env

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


@pytest.mark.parametrize("terminal_weight", [1.0, 0.0])
def test_the_backward_pass_hessian_is_casadi_s_hessian_of_the_lagrangian(terminal_weight):
    """lagrangian_hessian + 2R I = d^2 (f + lam^T g) / du^2 of reference_nlp, at a point off a 3 cm circle."""
    env = gym.make("OMRPathFollow-v0", path="circle:0.03")
    settings = MPCSettings(horizon=6, terminal_weight=terminal_weight)
    problem = problem_for_env(env, settings, env.unwrapped.path)
    ex = horizon_expressions(problem, ca.SX)
    lam, hessian = lagrangian_hessian(problem, ex, ca.SX)
    ours = ca.Function("ours", [ex.u, ex.p, lam], [hessian + 2.0 * problem.R * ca.DM.eye(6)])
    nlp = reference_nlp(problem, sym=ca.SX)
    lam_g = ca.SX.sym("lam_g", nlp["g"].numel())
    exact, _ = ca.hessian(nlp["f"] + ca.dot(lam_g, nlp["g"]), nlp["x"])
    reference = ca.Function("reference", [nlp["x"], nlp["p"], lam_g], [exact])
    rng = np.random.default_rng(3)
    for _ in range(3):
        u = rng.uniform(0.02, 0.3, 6)
        p = np.array([0.2 * rng.standard_normal(), 0.2 * rng.standard_normal(), rng.uniform(-3, 3), 0.05])
        multipliers = rng.standard_normal(18)
        want = np.array(reference(u, p, multipliers))
        got = np.array(ours(u, p, multipliers))
        assert np.abs(want).max() > 1.0  # a strongly curved problem, not a trivial one
        np.testing.assert_allclose(got, want, rtol=1e-8, atol=1e-8 * np.abs(want).max())
