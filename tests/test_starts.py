"""Starts given as path-frame errors (reset option "errors") and the near-path training starts."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from omr_gym import ENV_ID
from omr_gym.guard import WheelLimitGuard
from omr_gym.starts import NearPathStarts, near_path_errors
from omr_gym.vector_env import OMRPathFollowVectorEnv


@pytest.mark.parametrize("path", ["eight", "circle", "line", "random"])
def test_a_start_given_as_errors_is_observed_as_those_errors(path):
    env = gym.make(ENV_ID, path=path)
    errors = (0.12, -0.034, 0.56)
    obs, info = env.reset(seed=4, options={"errors": errors})
    np.testing.assert_allclose(obs, errors, rtol=1e-6, atol=0)  # float32
    np.testing.assert_allclose(info["tracking_errors"], errors, rtol=0, atol=1e-12)
    # s0 is the one the seed draws without the option; only the error is replaced.
    _, plain = env.reset(seed=4)
    if path != "random":  # (a random path is a new curve at every reset: same s0 there too, by the seed)
        assert info["s"] == plain["s"]
    # "s" fixes s0 as well.
    _, at = env.reset(seed=4, options={"errors": errors, "s": 0.3})
    assert at["s"] == 0.3


def test_the_errors_option_leaves_the_seeds_stream_as_it_was():
    env = gym.make(ENV_ID)
    env.reset(seed=7, options={"errors": (0.0, 0.0, 0.0)})
    after_errors = env.reset()[0]
    env.reset(seed=7)
    after_plain = env.reset()[0]
    np.testing.assert_array_equal(after_errors, after_plain)


def test_the_batched_env_takes_the_errors_option_for_every_sub_env():
    env = OMRPathFollowVectorEnv(num_envs=3, path="circle")
    obs, _ = env.reset(seed=0, options={"errors": (0.1, 0.02, -0.3)})
    np.testing.assert_allclose(obs, np.tile((0.1, 0.02, -0.3), (3, 1)), rtol=1e-6, atol=0)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"errors": (0.1, 0.2)}, "three finite numbers"),
        ({"errors": (0.0, 0.0, True)}, "three finite numbers"),
        ({"errors": (0.0, math.nan, 0.0)}, "three finite numbers"),
        ({"errors": (0.0, 1j, 0.0)}, "three finite numbers"),
        ({"errors": "0 0 0"}, "three finite numbers"),
        ({"errors": (0.0, 2e6, 0.0)}, r"must lie in \[-1e6, 1e6\] m"),
        ({"errors": (0.0, 0.0, 0.0), "pose": (0.0, 0.0, 0.0)}, "both fix the start"),
        ({"errors": (0.0, 0.0, 0.0), "scenario": "paper"}, "both fix the start"),
    ],
)
def test_bad_errors_options_are_refused_before_anything_changes(options, message):
    env = gym.make(ENV_ID)
    before = env.reset(seed=1)[0]
    with pytest.raises(ValueError, match=message):
        env.reset(options=options)
    with pytest.raises(ValueError, match=message):
        OMRPathFollowVectorEnv(num_envs=2).reset(options=options)
    # The refused reset changed nothing: the episode goes on from where it was.
    np.testing.assert_array_equal(env.unwrapped._observe(), before)


def test_near_path_errors_span_the_range_on_a_log_scale():
    rng = np.random.default_rng(0)
    draws = np.array([near_path_errors(rng, 1e-3) for _ in range(4000)])
    x_e, y_e, theta_e = np.abs(draws).T
    assert x_e.max() <= 0.4 and x_e.max() > 0.39  # x_e: the env's full range
    assert y_e.max() <= 0.7 and theta_e.max() <= math.pi / 2
    # |y_e| / 0.7 is f u, f log-uniform on [1e-3, 1] and u uniform on [0, 1]: the share in
    # [0.1, 1) is 1/3 (1 - 0.1 E[1/f | f >= 0.1]) = 1/3 (1 - 0.9 / ln 10) = 0.203, in [0.01, 0.1)
    # 1/3 (what the decade above passes down it passes on), below 1e-3 1e-3 E[1/f] = 0.999 / ln 1000 = 0.145.
    lateral = y_e / 0.7
    for low, high, expected in ((0.1, 1.0, 0.203), (0.01, 0.1, 1 / 3), (0.0, 1e-3, 0.145)):
        share = np.mean((lateral >= low) & (lateral < high))
        assert abs(share - expected) < 0.03, (low, high, share)  # 4000 draws: sd < 0.008
    assert near_path_errors(np.random.default_rng(5), 1.0) != near_path_errors(np.random.default_rng(6), 1.0)


def test_near_path_starts_take_the_share_asked_for():
    env = NearPathStarts(gym.make(ENV_ID, path="circle"), share=0.5, smallest=1e-3)
    obs = np.array([env.reset(seed=None if i else 11)[0] for i in range(600)])
    # Near starts have |y_e| <= 0.7 f and |theta_e| <= (pi/2) f; the env's own are spread over
    # the full range. The share with both below a tenth of their range is ~1/2 * (1/3 + ...) near
    # and (1/10)^2 = 1 % far: far from 0 and far from 1/2 + 1 %.
    close = np.mean((np.abs(obs[:, 1]) < 0.07) & (np.abs(obs[:, 2]) < math.pi / 20))
    assert 0.25 < close < 0.45, close
    none = NearPathStarts(gym.make(ENV_ID, path="circle"), share=0.0)
    plain = gym.make(ENV_ID, path="circle")
    for seed in range(5):
        np.testing.assert_array_equal(none.reset(seed=seed)[0], plain.reset(seed=seed)[0])
    every = NearPathStarts(gym.make(ENV_ID, path="circle"), share=1.0, smallest=1e-2)
    far = [np.abs(every.reset(seed=seed)[0]) for seed in range(50)]
    assert all(e[1] <= 0.7 and e[2] <= math.pi / 2 for e in far)
    assert np.median([e[1] for e in far]) < 0.7 * 0.25  # the median factor is 0.1, uniform below it


def test_near_path_starts_are_reproducible_and_leave_the_callers_start_alone():
    a = NearPathStarts(gym.make(ENV_ID, path="random"), share=0.7)
    b = NearPathStarts(gym.make(ENV_ID, path="random"), share=0.7)
    first = [a.reset(seed=3)[0], *(a.reset()[0] for _ in range(10))]
    second = [b.reset(seed=3)[0], *(b.reset()[0] for _ in range(10))]
    np.testing.assert_array_equal(first, second)
    # the caller's own start wins: a scenario, a pose, errors
    c = NearPathStarts(gym.make(ENV_ID, path="circle"), share=1.0)
    obs, _ = c.reset(options={"scenario": "paper"})
    np.testing.assert_array_equal(obs, gym.make(ENV_ID, path="circle").reset(options={"scenario": "paper"})[0])
    obs, _ = c.reset(options={"errors": (0.3, 0.2, 0.1)})
    np.testing.assert_allclose(obs, (0.3, 0.2, 0.1), rtol=1e-6, atol=0)


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_near_path_starts_pass_the_checks_and_rebuild_from_the_spec():
    env = WheelLimitGuard(NearPathStarts(gym.make(ENV_ID, observation="extended"), share=0.6, smallest=0.01))
    check_env(env.unwrapped)
    check_env(env, skip_render_check=True)
    rebuilt = gym.make(env.spec)
    inner = rebuilt.env
    assert isinstance(rebuilt, WheelLimitGuard) and isinstance(inner, NearPathStarts)
    assert (inner.share, inner.smallest) == (0.6, 0.01)
    np.testing.assert_array_equal(rebuilt.reset(seed=2)[0], env.reset(seed=2)[0])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"share": 1.5}, r"share must lie in \[0, 1\]"),
        ({"share": -0.1}, r"share must lie in \[0, 1\]"),
        ({"share": math.nan}, "share must be"),
        ({"smallest": 0.0}, r"smallest must lie in \(0, 1\]"),
        ({"smallest": 2.0}, r"smallest must lie in \(0, 1\]"),
        ({"smallest": "small"}, "smallest must be"),
    ],
)
def test_near_path_starts_refuse_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        NearPathStarts(gym.make(ENV_ID), **kwargs)


def test_near_path_starts_refuse_another_env():
    with pytest.raises(ValueError, match="OMRPathFollow-v0"):
        NearPathStarts(gym.make("Pendulum-v1"))
