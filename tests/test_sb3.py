"""SB3VecEnv: the batched env as Stable-Baselines3's VecEnv."""

from __future__ import annotations

import numpy as np
import pytest

from omr_gym.sb3 import SB3VecEnv
from omr_gym.vector_env import OMRPathFollowVectorEnv


def test_env_method_reset_on_some_indices_resets_only_those():
    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=4))
    venv.seed(0)
    venv.reset()
    for _ in range(5):
        venv.step(np.full((4, 1), 0.2, np.float32))
    before = venv.venv.state.copy()
    steps = venv.venv.elapsed_steps
    venv.env_method("reset", indices=[0])
    after = venv.venv.state
    assert venv.venv.elapsed_steps[0] == 0 and (venv.venv.elapsed_steps[1:] == steps[1:]).all()
    np.testing.assert_array_equal(after[1:], before[1:])
    assert not np.array_equal(after[0], before[0])


def test_env_method_refuses_other_methods_on_a_subset():
    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=3))
    with pytest.raises(ValueError, match="acts on every sub-env at once"):
        venv.env_method("close", indices=[1])
    assert venv.env_method("close") == [None, None, None]


def test_get_attr_gives_each_sub_envs_path():
    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2, paths=["eight", "circle"]))
    eight, circle = venv.get_attr("path")
    assert type(eight).__name__ == "FigureEight" and type(circle).__name__ == "Circle"


def test_episode_statistics_as_monitor_records_them():
    from stable_baselines3.common.evaluation import evaluate_policy

    class ConstantPolicy:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.full((len(obs), 1), 0.2, np.float32), None

    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2, max_episode_steps=30))
    venv.seed(3)
    venv.reset()
    total = np.zeros(2)
    for k in range(30):
        _, rewards, dones, infos = venv.step(np.full((2, 1), 0.2, np.float32))
        total += rewards
    assert dones.all() and [i["episode"]["l"] for i in infos] == [30, 30]
    np.testing.assert_allclose([i["episode"]["r"] for i in infos], total, rtol=1e-5)
    mean, std = evaluate_policy(ConstantPolicy(), venv, n_eval_episodes=4, warn=True)
    assert mean < 0 and np.isfinite(std)


@pytest.mark.parametrize("indices", [[0], None])
def test_a_reset_through_env_method_starts_the_episode_statistics_afresh(indices):
    """As SB3's Monitor does: the episode after a reset counts from that reset only."""
    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2, max_episode_steps=10))
    venv.seed(5)
    venv.reset()
    action = np.full((2, 1), 0.2, np.float32)
    since_start = np.zeros(2)
    for _ in range(4):
        since_start += venv.step(action)[1]
    venv.env_method("reset", indices=indices)
    reset = [0, 1] if indices is None else indices
    since_start[reset] = 0.0
    ends: dict[int, dict] = {}
    for _ in range(10):
        _, rewards, dones, infos = venv.step(action)
        for i in range(2):
            if i not in ends:
                since_start[i] += rewards[i]
                if dones[i]:
                    ends[i] = infos[i]["episode"]
    assert ends[0]["l"] == 10  # 10 steps after the reset, not 14
    assert ends[1]["l"] == 10  # sub-env 1 ran its own 10 steps (6 after sub-env 0's reset under [0])
    np.testing.assert_allclose([ends[0]["r"], ends[1]["r"]], since_start, rtol=1e-5)
