"""info["cost"]: the wheel limit's constraint cost, in both envs, and the metric that sums it."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import lockstep, uniform_actions
from gymnasium.vector import AutoresetMode

from agents.constant import ConstantSpeedAgent
from omr_gym import ENV_ID
from omr_gym.cost import SATURATION_TOLERANCE
from omr_gym.rollout import rollout
from omr_gym.vector_env import OMRPathFollowVectorEnv


def _excess(info: dict, q_limit: float, dt: float) -> float:
    """Delta times the excess of the largest commanded |q_i| over ``q_limit``, 0 within the tolerance."""
    peak = float(np.max(np.abs(info["wheel_speeds_commanded"])))
    return dt * (peak - q_limit) if peak > q_limit * (1.0 + SATURATION_TOLERANCE) else 0.0


def test_the_cost_is_the_excess_over_the_wheel_limit_of_a_saturating_episode():
    env = gym.make(ENV_ID, saturation="clip")  # VC: u_ref under clipping, over the limit in the bends
    _, info = env.reset(options={"scenario": "paper"})
    cfg = env.unwrapped.config
    total, over = 0.0, 0
    for _ in range(1200):
        _, _, terminated, truncated, info = env.step(np.array([cfg.u_ref]))
        assert info["cost"] == pytest.approx(_excess(info, cfg.robot.q_max, cfg.dt), rel=1e-12, abs=0.0)
        assert (info["cost"] > 0.0) == bool(info["saturated"])
        total += info["cost"]
        over += info["cost"] > 0.0
        if terminated or truncated:
            break
    assert over >= 5 and total > 1e-4  # it saturates, and the cost says by how much

    episode = rollout(gym.make(ENV_ID, saturation="clip"), ConstantSpeedAgent(cfg.u_ref), options={"scenario": "paper"})
    assert episode.metrics.saturated_steps == over
    assert episode.metrics.limit_excess == pytest.approx(total, rel=1e-12)


def test_a_guarded_agent_has_no_cost():
    from omr_gym.guard import GuardedAgent

    env = gym.make(ENV_ID, saturation="clip")
    episode = rollout(env, GuardedAgent(ConstantSpeedAgent(0.3)), options={"scenario": "paper"})
    assert episode.metrics.limit_excess == 0.0 and episode.metrics.saturated_steps == 0


def test_a_perturbed_robot_is_costed_against_its_true_limit():
    # Battery sag only: the true limit is below q_max, so a command between the two costs.
    env = gym.make(ENV_ID, perturbation={"battery_sag": 0.5})
    _, info = env.reset(seed=4)
    cfg = env.unwrapped.config
    costs_below_nominal = 0
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(np.array([0.25]))
        q_true = info["truth"]["q_max"]
        assert q_true < cfg.robot.q_max
        assert info["cost"] == pytest.approx(_excess(info, q_true, cfg.dt), rel=1e-12, abs=0.0)
        assert (info["cost"] > 0.0) == bool(info["truth"]["saturated"])
        costs_below_nominal += info["cost"] > 0.0 and not info["saturated"]
        if terminated or truncated:
            break
    assert costs_below_nominal > 0  # costed by the true limit, not flagged by the nominal one


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("kwargs", [{"saturation": "clip"}, {"perturbation": "realistic", "saturation": "scale"}])
def test_the_batched_env_gives_the_single_envs_cost(mode, kwargs):
    n = 3
    batched = OMRPathFollowVectorEnv(num_envs=n, max_episode_steps=40, autoreset_mode=mode, **kwargs)
    counts = lockstep(
        batched,
        lambda i: gym.make(ENV_ID, max_episode_steps=40, **kwargs),
        uniform_actions(n, 120, seed=5),
        seed=9,
        mode=mode,
        keys=("cost", "saturated"),
    )
    assert counts["saturated"] > 0  # some steps had a cost to compare
