"""``path=[names]``: a path drawn per reset from the reset's generator, identical in both envs."""

from __future__ import annotations

from collections import Counter

import gymnasium as gym
import numpy as np
import pytest

from omr_gym import ENV_ID
from omr_gym.vector_env import OMRPathFollowVectorEnv

CHOICE = ["eight", "circle", "random"]


def _kind(path) -> str:
    return type(path).__name__


def test_single_env_draws_every_choice_reproducibly_from_the_reset_seed():
    env = gym.make(ENV_ID, path=CHOICE, observation="extended")
    kinds = [_kind(env.reset(seed=seed)[1]["path"]) for seed in range(60)]
    again = [_kind(env.reset(seed=seed)[1]["path"]) for seed in range(60)]
    assert kinds == again
    counts = Counter(kinds)
    assert set(counts) == {"FigureEight", "Circle", "StarCurve"}
    assert min(counts.values()) >= 10  # uniform: 20 expected each
    # Unseeded resets continue the generator: later episodes draw other paths.
    env.reset(seed=0)
    assert len({_kind(env.reset()[1]["path"]) for _ in range(30)}) == 3


def test_batched_env_matches_single_envs_across_resets():
    n, steps = 4, 160
    venv = OMRPathFollowVectorEnv(
        num_envs=n, path=CHOICE, observation="extended", max_episode_steps=20, autoreset_mode="same-step"
    )
    singles = [gym.make(ENV_ID, path=CHOICE, observation="extended", max_episode_steps=20) for _ in range(n)]
    obs, infos = venv.reset(seed=11)
    for i, env in enumerate(singles):
        o, info = env.reset(seed=11 + i)
        np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-12)
        assert _kind(infos["path"][i]) == _kind(info["path"])
    kinds = set()
    rng = np.random.default_rng(0)
    for _ in range(steps):
        actions = rng.uniform(0.0, 0.4, size=(n, 1)).astype(np.float32)
        obs, rewards, terminated, truncated, infos = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, info = env.step(actions[i])
            assert (te, tr) == (bool(terminated[i]), bool(truncated[i]))
            assert rewards[i] == pytest.approx(r, rel=0, abs=1e-12)
            if te or tr:
                o, info = env.reset()
                assert infos["path"][i].length == pytest.approx(info["path"].length, abs=1e-12)
                kinds.add(_kind(info["path"]))
            np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-12)
    assert kinds == {"FigureEight", "Circle", "StarCurve"}  # the lockstep crossed every kind of path


@pytest.mark.parametrize(
    ("path", "match"),
    [
        ([], "empty"),
        (["eight", 3], "must be a path name"),
        (["eight", "line"], "open path"),
        (["eight", "square"], "square"),
    ],
)
def test_bad_choices_raise(path, match):
    with pytest.raises(ValueError, match=match):
        gym.make(ENV_ID, path=path)
    with pytest.raises(ValueError, match=match):
        OMRPathFollowVectorEnv(num_envs=2, path=path)


def test_waypoints_given_as_nested_lists_are_not_a_choice():
    env = gym.make(ENV_ID, path=[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0], [0.0, 0.0]])
    _, info = env.reset(seed=0)
    assert _kind(info["path"]) not in ("FigureEight", "Circle", "StarCurve")
