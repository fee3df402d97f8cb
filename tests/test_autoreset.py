"""The batched env in its three autoreset modes, in lockstep with Gymnasium's SyncVectorEnv."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import lockstep, uniform_actions
from gymnasium.vector import AutoresetMode

from omr_gym import ENV_ID
from omr_gym.vector_env import OMRPathFollowVectorEnv

KEYS = ("s", "pose", "tracking_errors", "max_feasible_speed", "saturated", "cost_tracking", "wheel_speeds_applied")


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("kwargs", [{}, {"max_distance": 0.5, "saturation": "scale", "observation": "extended"}])
def test_lockstep_with_sync_vector_env(mode, kwargs):
    n, max_steps = 4, 30
    batched = OMRPathFollowVectorEnv(num_envs=n, max_episode_steps=max_steps, autoreset_mode=mode, **kwargs)
    counts = lockstep(
        batched,
        lambda i: gym.make(ENV_ID, max_episode_steps=max_steps, **kwargs),
        uniform_actions(n, 100, seed=1),
        seed=7,
        mode=mode,
        keys=KEYS,
    )
    assert counts["ends"] >= n * 3  # several episodes ended in every sub-env


def test_gymnasium_vector_wrappers_accept_the_next_step_env():
    envs = gym.make_vec(ENV_ID, num_envs=4, vectorization_mode="vector_entry_point", max_episode_steps=20)
    envs = gym.wrappers.vector.NormalizeObservation(envs)
    envs = gym.wrappers.vector.DtypeObservation(envs, np.float64)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    envs.reset(seed=0)
    returns = []
    for _ in range(45):
        obs, _, _, _, infos = envs.step(np.full((4, 1), 0.2, np.float32))
        assert obs.dtype == np.float64 and np.all(np.isfinite(obs))
        if "episode" in infos:
            returns += list(infos["episode"]["r"][infos["_episode"]])
    assert len(returns) == 8 and all(r < 0 for r in returns)


def test_bad_autoreset_modes_are_refused():
    with pytest.raises(ValueError, match="unknown autoreset_mode 'always'; valid choices: 'next-step'"):
        OMRPathFollowVectorEnv(num_envs=2, autoreset_mode="always")
    with pytest.raises(ValueError, match="unknown autoreset_mode"):
        OMRPathFollowVectorEnv(num_envs=2, autoreset_mode=3)


@pytest.mark.parametrize("perturbation", ["nominal", "realistic"])
def test_disabled_autoreset_follows_sync_vector_env_with_the_caller_s_masked_resets(perturbation):
    n, max_steps = 4, 25
    kwargs = {"max_episode_steps": max_steps, "max_distance": 0.6, "perturbation": perturbation}
    batched = OMRPathFollowVectorEnv(num_envs=n, autoreset_mode="disabled", **kwargs)
    assert batched.metadata["autoreset_mode"] is AutoresetMode.DISABLED
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make(ENV_ID, **kwargs) for _ in range(n)], autoreset_mode=AutoresetMode.DISABLED
    )
    a, _ = batched.reset(seed=11)
    b, _ = sync.reset(seed=11)
    np.testing.assert_allclose(a, b, atol=1e-6)
    actions = uniform_actions(n, 90, seed=2)
    resets = 0
    for u in actions:
        a, ra, ta, tra, ia = batched.step(u)
        b, rb, tb, trb, ib = sync.step(u)
        np.testing.assert_allclose(a, b, atol=1e-6)
        np.testing.assert_allclose(ra, rb, rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(ta, tb)
        np.testing.assert_array_equal(tra, trb)
        np.testing.assert_allclose(ia["s"], ib["s"], atol=1e-9)
        done = ta | tra
        if done.any():  # nothing was reset by the step: the caller resets the finished sub-envs
            with pytest.raises(RuntimeError, match=r"ended and autoreset_mode is 'disabled'"):
                batched.step(u)
            a, _ = batched.reset(options={"reset_mask": done})
            b, _ = sync.reset(options={"reset_mask": done})
            np.testing.assert_allclose(a, b, atol=1e-6)
            resets += int(done.sum())
    assert resets >= n  # every sub-env ended and was reset at least once
