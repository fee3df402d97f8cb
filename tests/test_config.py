"""EnvConfig is the one source of the env's settings; the validators refuse bad values."""

from __future__ import annotations

import inspect
import math
from dataclasses import fields

import gymnasium as gym
import numpy as np
import pytest

from omr_gym import ENV_ID
from omr_gym.config import CONFIG_KWARGS, PAPER, EnvConfig, Observation, make_config
from omr_gym.control_law import ControlGains
from omr_gym.robot import RobotParams
from omr_gym.saturation import Saturation
from omr_gym.validation import finite_float, non_negative_int, positive_float, positive_int
from omr_gym.vector_env import OMRPathFollowVectorEnv


def test_defaults_are_the_papers_section_5():
    assert (PAPER.u_ref, PAPER.robot.q_max, PAPER.dt, PAPER.R) == (0.2, 0.3, 0.05, 0.01)
    assert PAPER.Q == (0.1, 1.0, 0.1)
    assert (PAPER.gains.k1, PAPER.gains.k2, PAPER.gains.k3) == (1.1, 0.8, 10.0)
    assert PAPER.robot.wheel_distance == 0.2 and PAPER.robot.wheel_angle == pytest.approx(math.pi / 6)
    assert PAPER.saturation is Saturation.CLIP and PAPER.observation is Observation.ERRORS


def test_both_envs_build_the_same_config_from_the_same_keywords():
    kwargs = {
        "saturation": "priority",
        "priority_share": 0.25,
        "q_max": 0.35,
        "u_ref": 0.15,
        "dt": 0.1,
        "observation": "extended",
        "gains": {"k1": 0.9},
        "Q": [1, 1, 1],
    }
    single = gym.make(ENV_ID, **kwargs).unwrapped.config
    batched = OMRPathFollowVectorEnv(num_envs=2, **kwargs).config
    assert single == batched == make_config(**kwargs)
    assert single.robot.q_max == 0.35 and single.gains == ControlGains(k1=0.9) and single.Q == (1.0, 1.0, 1.0)


def test_the_envs_signatures_do_not_copy_the_defaults():
    # The keyword list and its defaults stand once, in EnvConfig: the envs take **config.
    for cls in (gym.make(ENV_ID).unwrapped.__class__, OMRPathFollowVectorEnv):
        params = inspect.signature(cls.__init__).parameters
        assert not set(params) & {f.name for f in fields(EnvConfig)}, cls
    assert set(CONFIG_KWARGS) == {f.name for f in fields(EnvConfig)} | {"q_max"}


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"q_max": True}, "q_max must be a number"),
        ({"u_ref": True}, "u_ref must be a number"),
        ({"dt": np.nan}, "dt must be finite"),
        ({"u_ref": 0.5}, "must not exceed u_max"),
        ({"Q": (1, 2)}, "three non-negative weights"),
        ({"Q": (1, -2, 3)}, "Q must be non-negative"),
        ({"observation": "pixels"}, "unknown observation 'pixels'; valid choices: 'errors', 'extended'"),
        ({"saturation": "soft"}, "unknown saturation"),
        ({"robot": {"mass": 3}}, "unknown robot fields"),
        ({"robot": RobotParams(), "q_max": -1}, "q_max must be positive"),
        ({"gains": {"k2": 1.5}}, "k2 must lie in"),
        ({"gains": {"k1": False}}, "k1 must be a number"),
        ({"priority_share": 1.5}, "priority_share must lie in"),
        ({"speed": 1}, "unknown env arguments"),
    ],
)
def test_bad_settings_are_refused_with_the_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)
    with pytest.raises(ValueError, match=match):
        OMRPathFollowVectorEnv(num_envs=1, **kwargs)


def test_config_parses_strings_into_choices_and_stays_frozen():
    cfg = EnvConfig(saturation="scale", observation="extended", integrator="exact")
    assert cfg.saturation is Saturation.SCALE and cfg.observation is Observation.EXTENDED
    assert cfg == EnvConfig(saturation=Saturation.SCALE, observation=Observation.EXTENDED, integrator="exact")
    with pytest.raises(AttributeError):
        cfg.u_ref = 0.3  # type: ignore[misc]


@pytest.mark.parametrize("value", [True, "1", None, [1.0], complex(1, 1)])
def test_validators_refuse_what_is_not_a_number(value):
    with pytest.raises(ValueError, match="x must be a number"):
        finite_float("x", value)


def test_validators_accept_numpy_numbers_and_check_ranges():
    assert finite_float("x", np.float32(0.5)) == 0.5 and finite_float("x", np.array([2.0])) == 2.0
    assert positive_int("n", np.int64(3)) == 3 and non_negative_int("n", 0) == 0
    for bad, match in ((0.0, "positive"), (-1.0, "positive")):
        with pytest.raises(ValueError, match=match):
            positive_float("x", bad)
    for bad in (True, 2.0, "2"):
        with pytest.raises(ValueError, match="n must be an integer"):
            positive_int("n", bad)
    with pytest.raises(ValueError, match="n must be a positive integer"):
        positive_int("n", 0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"action_scale": "normalized"}, "unknown action_scale 'normalized'; valid choices: 'physical', 'unit'"),
        (
            {"Q": np.eye(3)},
            r"Q must be three non-negative weights \(the diagonal of Q\), got an array of shape \(3, 3\)",
        ),
    ],
)
def test_messages_name_the_keyword(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)


def test_adapters_refuse_what_they_do_not_adapt():
    from omr_gym.guard import WheelLimitGuard
    from omr_gym.sb3 import SB3VecEnv

    with pytest.raises(ValueError, match="SB3VecEnv adapts omr_gym's batched env, got SyncVectorEnv"):
        SB3VecEnv(gym.make_vec(ENV_ID, num_envs=2, vectorization_mode="sync"))
    with pytest.raises(ValueError, match="WheelLimitGuard wraps OMRPathFollow-v0"):
        WheelLimitGuard(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="num_envs must be a positive integer, got -1"):
        OMRPathFollowVectorEnv(num_envs=-1)
