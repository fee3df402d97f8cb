"""The batched env in both autoreset modes, in lockstep with Gymnasium's SyncVectorEnv."""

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
        OMRPathFollowVectorEnv(num_envs=2, autoreset_mode=AutoresetMode.DISABLED)
