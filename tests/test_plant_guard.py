"""The perturbed robot's guard: no true wheel over the true limit on a delayed, lagging, sagging robot."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from omr_gym import ENV_ID
from omr_gym.guard import GUARD_MARGIN, PlantGuard, PlantGuardedAgent, PlantWheelLimitGuard, float32_below
from omr_gym.rollout import rollout

#: Robots whose only imperfections are what the guard knows: delay, motor lag, battery sag.
ROBOTS = [
    {"delay_steps": 1, "motor_time_constant": 0.05, "battery_sag": 0.12},
    {"delay_steps": 2, "motor_time_constant": 0.1, "battery_sag": 0.3},
    {"delay_steps": 3, "motor_time_constant": 0.0, "battery_sag": 0.2},
    {"delay_steps": 0, "motor_time_constant": 0.05, "battery_sag": 0.25},
]
PATHS = ["eight", "circle:0.4", "random"]


def _episode(env: gym.Env, actions, seed: int) -> tuple[int, float]:
    """Steps with a commanded wheel over the TRUE limit, and the summed constraint cost."""
    env.reset(seed=seed)
    over, cost = 0, 0.0
    for a in actions:
        _, _, terminated, truncated, info = env.step(np.array([a], np.float32))
        over += bool(info["truth"]["saturated"])
        cost += info["cost"]
        if terminated or truncated:
            break
    return over, cost


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    robot=st.sampled_from(ROBOTS),
    path=st.sampled_from(PATHS),
    seed=st.integers(0, 10_000),
    actions=st.lists(st.floats(-0.1, 0.5, allow_nan=False), min_size=20, max_size=60),
    repeat=st.integers(2, 6),
)
def test_no_true_wheel_exceeds_the_true_limit_under_adversarial_actions(robot, path, seed, actions, repeat):
    # Runs of repeated actions: fast bursts into the bends, stops, and the box's edges.
    sequence = [a for a in actions for _ in range(repeat)] + [0.5] * 40
    env = PlantWheelLimitGuard(gym.make(ENV_ID, path=path, perturbation=robot, max_episode_steps=400))
    over, cost = _episode(env, sequence, seed)
    assert over == 0 and cost == 0.0


@pytest.mark.parametrize("robot", ROBOTS)
def test_unguarded_the_same_robot_breaks_its_limit(robot):
    """The control: the guard is what keeps the wheels in."""
    over, cost = _episode(gym.make(ENV_ID, perturbation=robot), [0.4] * 300, seed=3)
    assert over > 0 and cost > 0.0


@pytest.mark.parametrize("robot", ROBOTS[:2])
def test_the_agent_wrapper_guards_like_the_env_wrapper(robot):
    from agents.constant import ConstantSpeedAgent

    env = gym.make(ENV_ID, perturbation=robot)
    episode = rollout(env, PlantGuardedAgent(ConstantSpeedAgent(0.4), env.unwrapped.config), seed=5)
    assert episode.metrics.saturated_steps == 0 and episode.metrics.limit_excess == 0.0
    assert episode.travel > 3.0  # it drives: a filter, not a brake


def test_on_the_papers_robot_it_is_the_wheel_limit_guard():
    """No delay, no lag, no sag: the bound is the closed-form largest feasible speed."""
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=2)
    guard = PlantGuard(env.unwrapped.config, margin=GUARD_MARGIN)
    for _ in range(50):
        limit = guard.speed_limit(info, info.get("path", env.unwrapped.path))
        assert limit == pytest.approx((1 - GUARD_MARGIN) * info["max_feasible_speed"], rel=1e-12)
        _, _, _, _, info = env.step(np.array([0.2], np.float32))


def test_float32_actions_never_cross_the_limit():
    env = gym.make(ENV_ID, action_scale="unit")
    config = env.unwrapped.config
    rng = np.random.default_rng(0)
    for limit in rng.uniform(1e-4, 0.4, 500):
        action = float32_below(limit, limit, config)
        assert action.dtype == np.float32
        assert (float(action[0]) + 1.0) * 0.5 * config.u_max <= limit


@pytest.mark.parametrize(
    ("margin", "match"), [(-0.1, "margin must lie in"), (1.0, "margin must lie in"), (True, "margin")]
)
def test_bad_margins_are_refused(margin, match):
    with pytest.raises(ValueError, match=match):
        PlantGuard(gym.make(ENV_ID).unwrapped.config, margin)


def test_the_plant_guard_passes_gymnasiums_env_checker_and_is_recreated_from_its_spec():
    from gymnasium.utils.env_checker import check_env

    env = PlantWheelLimitGuard(gym.make(ENV_ID, perturbation="realistic"), margin=0.05)
    check_env(env, skip_render_check=True)
    remade = gym.make(env.spec)
    assert isinstance(remade, PlantWheelLimitGuard) and remade.plant_guard.margin == 0.05
