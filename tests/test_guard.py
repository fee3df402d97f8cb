"""The wheel-limit guard, written once: as a function, an agent wrapper and env wrappers."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from agents.constant import ConstantSpeedAgent
from omr_gym import ENV_ID
from omr_gym.backend import MATH
from omr_gym.guard import (
    GUARD_MARGIN,
    FeasibleSpeedAction,
    FeasibleSpeedAgent,
    GuardedAgent,
    WheelLimitGuard,
    feasible_speed,
    guard_speed,
)
from omr_gym.rollout import rollout
from omr_gym.sb3 import SB3VecEnv, SB3WheelLimitGuard
from omr_gym.vector_env import OMRPathFollowVectorEnv


def test_guard_speed_on_floats_and_arrays():
    assert guard_speed(0.1, 0.3, MATH) == 0.1
    assert guard_speed(0.5, 0.3, MATH) == pytest.approx(0.3 * (1 - GUARD_MARGIN), rel=0, abs=1e-15)
    out = guard_speed(np.array([0.1, 0.5]), np.array([0.3, 0.3]))
    np.testing.assert_array_equal(out, [0.1, 0.3 * (1 - GUARD_MARGIN)])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_a_guarded_fast_agent_never_saturates_in_either_dtype(dtype):
    # 0.4 m/s (u_max) saturates the wheels on the paper scenario; the guard keeps every
    # commanded wheel within q_max, also after the float32 cast of the action.
    env = gym.make(ENV_ID)
    raw = rollout(env, ConstantSpeedAgent(0.4), options={"scenario": "paper"}, action_dtype=dtype)
    guarded = rollout(env, GuardedAgent(ConstantSpeedAgent(0.4)), options={"scenario": "paper"}, action_dtype=dtype)
    assert raw.metrics.saturated_steps > 100
    assert guarded.metrics.saturated_steps == 0
    assert guarded.metrics.max_wheel_speed_commanded <= 0.3


def test_the_gymnasium_wrapper_filters_any_action():
    env = WheelLimitGuard(gym.make(ENV_ID))
    _, info = env.reset(options={"scenario": "paper"})
    rng = np.random.default_rng(0)
    for _ in range(300):
        limit = info["max_feasible_speed"]
        action = rng.uniform(-0.2, 0.8, size=1).astype(np.float32)
        _, _, terminated, truncated, info = env.step(action)
        assert not info["saturated"]
        assert info["action"] <= limit and info["action"] == pytest.approx(
            min(max(action[0], 0.0), 0.4, limit), rel=2e-6
        )
        if terminated or truncated:
            break
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan], np.float32))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_guards_excess_is_the_peak_wheels_excess_of_the_unguarded_command(seed):
    # The same start stepped once at u_max behind the guard and without it (no saturation):
    # the guard reports how far the unguarded command's peak wheel was over q_max, and its
    # penalty takes w times it off the reward of the guarded step.
    w = 2.5
    guarded = WheelLimitGuard(gym.make(ENV_ID, action_scale="unit"), penalty=w)
    plain = WheelLimitGuard(gym.make(ENV_ID, action_scale="unit"))
    unguarded = gym.make(ENV_ID, action_scale="unit", saturation="none")
    for env in (guarded, plain, unguarded):
        env.reset(seed=seed)
    top = np.array([1.0], np.float32)  # u_R = u_max = 0.4 m/s, over the limit at these starts
    _, reward, _, _, info = guarded.step(top)
    _, plain_reward, _, _, plain_info = plain.step(top)
    _, _, _, _, raw = unguarded.step(top)
    excess = np.max(np.abs(raw["wheel_speeds_commanded"])) - 0.3
    assert raw["saturated"] and not info["saturated"]
    assert info["guard_excess"] == pytest.approx(excess, rel=1e-9)
    assert plain_info["guard_excess"] == info["guard_excess"]
    assert plain_reward == pytest.approx(-(info["cost_tracking"] + info["cost_speed"]), rel=1e-12)
    assert reward == pytest.approx(plain_reward - w * excess, rel=1e-9)


def test_the_guard_charges_nothing_for_a_command_within_the_limit():
    env = WheelLimitGuard(gym.make(ENV_ID), penalty=10.0)
    _, info = env.reset(options={"scenario": "paper"})
    for _ in range(50):
        u = 0.9 * info["max_feasible_speed"]
        _, reward, _, _, info = env.step(np.array([u], np.float32))
        assert info["guard_excess"] == 0.0
        assert reward == pytest.approx(-(info["cost_tracking"] + info["cost_speed"]), rel=1e-12)


@pytest.mark.parametrize("penalty", [-1.0, float("nan"), True, "1"])
def test_the_guard_refuses_a_penalty_that_is_not_a_non_negative_number(penalty):
    with pytest.raises(ValueError, match="penalty"):
        WheelLimitGuard(gym.make(ENV_ID), penalty=penalty)


def test_guarded_agent_keeps_the_wrapped_agents_attributes():
    agent = GuardedAgent(ConstantSpeedAgent(0.3))
    assert agent.speed == 0.3
    agent.reset()


def test_the_sb3_guard_filters_every_sub_env():
    venv = SB3WheelLimitGuard(SB3VecEnv(OMRPathFollowVectorEnv(num_envs=8), info_keys=("saturated", "action")))
    venv.seed(0)
    venv.reset()
    for _ in range(50):
        _, _, _, infos = venv.step(np.full((8, 1), 0.4, np.float32))
        assert not any(i["saturated"] for i in infos)
    assert all(i["action"] < 0.4 for i in infos)


def test_unit_action_scale_through_rollout_and_guard():
    physical = rollout(gym.make(ENV_ID), ConstantSpeedAgent(0.2), options={"scenario": "paper"})
    unit_env = gym.make(ENV_ID, action_scale="unit")
    assert (unit_env.action_space.low[0], unit_env.action_space.high[0]) == (-1.0, 1.0)
    unit = rollout(unit_env, ConstantSpeedAgent(0.2), options={"scenario": "paper"})
    assert unit.cost == pytest.approx(physical.cost, rel=1e-12)
    guarded = WheelLimitGuard(gym.make(ENV_ID, action_scale="unit"))
    _, info = guarded.reset(options={"scenario": "paper"})
    for _ in range(100):
        limit = info["max_feasible_speed"]
        _, _, _, _, info = guarded.step(np.array([1.0], np.float32))  # u_max = 0.4 m/s, over the limit
        assert not info["saturated"] and info["action"] == pytest.approx(min(0.4, limit), rel=2e-6)


def test_rollout_refuses_a_rescaled_action_space_and_accepts_an_unbounded_one():
    agent = ConstantSpeedAgent(0.2)
    message = r"rescaled the env's action space from \[0, 0.4\] to \[-1, 1\].*action_scale='unit'"
    with pytest.raises(ValueError, match=message):
        rollout(gym.wrappers.RescaleAction(gym.make(ENV_ID), np.float32(-1), np.float32(1)), agent, seed=0, max_steps=3)
    plain = rollout(gym.make(ENV_ID), agent, seed=0, max_steps=50)
    clipped = rollout(gym.wrappers.ClipAction(gym.make(ENV_ID)), agent, seed=0, max_steps=50)
    assert clipped.cost == plain.cost  # the same u_R reaches the robot


class _Returns:
    def __init__(self, value):
        self.value = value

    def reset(self):
        pass

    def act(self, observation, info):
        return self.value


@pytest.mark.parametrize("value", ["0.2", True, None, np.array([0.2, 0.3]), float("nan")])
def test_rollout_refuses_what_is_not_a_speed_naming_the_agent(value):
    with pytest.raises(ValueError, match=r"agent\.act's u_R"):
        rollout(gym.make(ENV_ID), _Returns(value), seed=0, max_steps=3)


@pytest.mark.parametrize("value", [0.2, np.float32(0.2), np.array([0.2]), np.array(0.2), 1])
def test_rollout_accepts_numbers_and_one_element_arrays(value):
    assert rollout(gym.make(ENV_ID), _Returns(value), seed=0, max_steps=3).steps == 3


def test_the_guard_passes_gymnasiums_env_checker_and_is_recreated_from_its_spec():
    # A wrapper without RecordConstructorArgs has a spec that cannot be remade (Gymnasium's
    # check_env refuses it, and gym.make(spec) loses the guard's penalty).
    from gymnasium.utils.env_checker import check_env

    env = WheelLimitGuard(gym.make(ENV_ID, saturation="scale"), penalty=2.5)
    check_env(env, skip_render_check=True)
    remade = gym.make(env.spec)
    assert isinstance(remade, WheelLimitGuard) and remade.penalty == 2.5
    assert remade.unwrapped.config.saturation == env.unwrapped.config.saturation


# ------------------------------------------------------------------------- the action relative to the feasible speed
def test_feasible_speed_maps_the_action_box_onto_zero_to_the_guards_limit():
    assert feasible_speed(-1.0, 0.3, 0.4) == 0.0
    assert feasible_speed(1.0, 0.3, 0.4) == pytest.approx(0.3 * (1 - GUARD_MARGIN), rel=0, abs=1e-15)
    assert feasible_speed(1.0, 0.3, 0.4) == guard_speed(1.0, 0.3, MATH)
    assert feasible_speed(0.0, 0.3, 0.4) == pytest.approx(0.15 * (1 - GUARD_MARGIN))
    assert feasible_speed(7.0, 0.3, 0.4) == feasible_speed(1.0, 0.3, 0.4)  # clipped to the box
    assert feasible_speed(-7.0, 0.3, 0.4) == 0.0
    assert feasible_speed(1.0, float("inf"), 0.4) == 0.4  # no wheel turns with u_R: u_max


def test_feasible_speed_centred_on_the_reference_maps_zero_to_u_ref_within_the_limit():
    top = 0.3 * (1 - GUARD_MARGIN)
    assert feasible_speed(0.0, 0.3, 0.4, u_ref=0.2) == 0.2
    assert feasible_speed(-1.0, 0.3, 0.4, u_ref=0.2) == 0.0
    assert feasible_speed(1.0, 0.3, 0.4, u_ref=0.2) == pytest.approx(top, rel=0, abs=1e-15)
    assert feasible_speed(-0.5, 0.3, 0.4, u_ref=0.2) == pytest.approx(0.1)
    assert feasible_speed(0.5, 0.3, 0.4, u_ref=0.2) == pytest.approx(0.5 * (0.2 + top))
    assert feasible_speed(9.0, 0.3, 0.4, u_ref=0.2) == feasible_speed(1.0, 0.3, 0.4, u_ref=0.2)
    # a limit below u_ref: the action 0 is already the limit, and nothing exceeds it
    assert feasible_speed(0.0, 0.15, 0.4, u_ref=0.2) == feasible_speed(1.0, 0.15, 0.4, u_ref=0.2)
    assert feasible_speed(-1.0, 0.15, 0.4, u_ref=0.2) == 0.0
    assert feasible_speed(0.0, float("inf"), 0.4, u_ref=0.2) == 0.2
    assert feasible_speed(1.0, float("inf"), 0.4, u_ref=0.2) == 0.4
    # monotone and continuous across the kink at 0, below the guard's limit everywhere
    for limit in (0.05, 0.19, 0.2, 0.21, 0.33):
        a = np.linspace(-1.0, 1.0, 2001)
        u = np.array([feasible_speed(float(x), limit, 0.4, u_ref=0.2) for x in a])
        assert np.all(np.diff(u) >= 0.0) and np.max(np.abs(np.diff(u))) < 2e-3 * limit
        assert np.all(u <= guard_speed(1.0, limit, MATH) + 1e-15)


@pytest.mark.parametrize("scale, centre", [("unit", "half"), ("physical", "half"), ("unit", "reference")])
def test_no_action_of_the_feasible_speed_wrapper_commands_a_wheel_over_the_limit(scale, centre):
    env = FeasibleSpeedAction(gym.make(ENV_ID, path="eight", action_scale=scale, max_episode_steps=400), centre=centre)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    q_max = env.unwrapped.config.robot.q_max
    rng = np.random.default_rng(0)
    _, info = env.reset(seed=0)
    top = []
    for k in range(400):
        # adversarial: the box's edges, far beyond them, and uniform draws
        a = rng.choice([1.0, 1e6, -1e6, -1.0, float(rng.uniform(-1.0, 1.0))])
        limit = info["max_feasible_speed"]
        _, _, terminated, truncated, info = env.step(np.array([a], np.float32))
        assert np.max(np.abs(info["wheel_speeds_commanded"])) <= q_max, k
        if a >= 1.0:
            top.append((info["action"], limit))
        if terminated or truncated:
            break
    assert len(top) > 50
    for applied, limit in top:  # action 1 is the guard's limit (or u_max, the env's own clip)
        assert applied == pytest.approx(min((1 - GUARD_MARGIN) * limit, 0.4), rel=1e-6)


@pytest.mark.parametrize("centre", ["half", "reference"])
def test_the_feasible_speed_agent_acts_as_the_wrapper_maps_the_policys_action(centre):
    class UnitSpeeds:  # what a PolicyAgent of a [-1, 1] policy returns: u = (a + 1) u_max / 2
        env_observation = "errors"

        def __init__(self, actions):
            self.actions, self.k = actions, 0

        def reset(self):
            self.k = 0

        def act(self, obs, info):
            self.k += 1
            return (self.actions[self.k - 1] + 1.0) * 0.2

    actions = np.random.default_rng(1).uniform(-1.0, 1.0, 300)
    wrapped = FeasibleSpeedAction(gym.make(ENV_ID, max_episode_steps=300, u_ref=0.15), centre=centre)
    wrapped.reset(seed=5)
    rewards = [wrapped.step(np.array([a], np.float32))[1] for a in actions]
    env = gym.make(ENV_ID, max_episode_steps=300, u_ref=0.15)
    episode = rollout(env, FeasibleSpeedAgent(UnitSpeeds(actions), centre=centre, u_ref=0.15), seed=5)
    np.testing.assert_allclose(-episode.cost, np.sum(rewards), rtol=1e-6)
    assert episode.metrics.saturated_steps == 0
    other = "half" if centre == "reference" else "reference"  # the other reading is another episode
    wrong = rollout(env, FeasibleSpeedAgent(UnitSpeeds(actions), centre=other, u_ref=0.15), seed=5)
    assert abs(wrong.cost - episode.cost) > 1e-3 * episode.cost


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_the_feasible_speed_wrapper_passes_the_checks_and_rebuilds_from_its_spec():
    from gymnasium.utils.env_checker import check_env

    env = FeasibleSpeedAction(gym.make(ENV_ID, observation="extended", action_scale="unit"))
    check_env(env, skip_render_check=True)
    rebuilt = gym.make(env.spec)
    assert isinstance(rebuilt, FeasibleSpeedAction) and rebuilt.centre == "half"
    centred = gym.make(FeasibleSpeedAction(gym.make(ENV_ID), centre="reference").spec)
    assert isinstance(centred, FeasibleSpeedAction) and centred.centre == "reference"
    with pytest.raises(ValueError, match="OMRPathFollow-v0"):
        FeasibleSpeedAction(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="centre must be one of half, reference, got 'middle'"):
        FeasibleSpeedAction(gym.make(ENV_ID), centre="middle")
    with pytest.raises(ValueError, match="u_max must be positive"):
        FeasibleSpeedAgent(ConstantSpeedAgent(0.1), u_max=0.0)
    with pytest.raises(ValueError, match="u_ref must be positive"):
        FeasibleSpeedAgent(ConstantSpeedAgent(0.1), u_ref=-0.1)
    with pytest.raises(ValueError, match="centre must be one of"):
        FeasibleSpeedAgent(ConstantSpeedAgent(0.1), centre="ref")
