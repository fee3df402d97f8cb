"""The batched env against N single envs, and its Stable-Baselines3 adapter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from conftest import lockstep, uniform_actions
from gymnasium.vector import AutoresetMode

import omr_gym
from omr_gym import ENV_ID
from omr_gym.sb3 import SB3VecEnv
from omr_gym.vector_env import OMRPathFollowVectorEnv

SEED = 123


#: The info keys compared with the single envs at every step.
KEYS = ("pose", "s", "path", "wheel_speeds_commanded", "wheel_speeds_applied", "cost_tracking", "speed", "saturated")


def _lockstep(n: int, steps: int, seed: int = SEED, actions_seed: int = 0, **kwargs):
    """Step the batched env and n single envs with the same actions; return the event counts."""
    max_steps = kwargs.pop("max_episode_steps", 1200)
    venv = gym.make_vec(
        ENV_ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        max_episode_steps=max_steps,
        autoreset_mode="same-step",
        **kwargs,
    )
    actions = uniform_actions(n, steps, actions_seed)
    return lockstep(
        venv, lambda i: gym.make(ENV_ID, max_episode_steps=max_steps, **kwargs), actions, seed=seed, keys=KEYS
    )


@pytest.mark.parametrize(
    "kwargs",
    [
        {},
        {"observation": "extended", "saturation": "priority", "integrator": "exact"},
        {"path": "circle", "saturation": "scale", "wheel_penalty": 2.0},
        {"path": "line", "observation": "extended"},
    ],
)
def test_lockstep_with_single_envs_across_resets(kwargs):
    # A short time limit and a tight distance bound make both kinds of episode end frequent.
    counts = _lockstep(4, 150, max_episode_steps=40, max_distance=0.6, **kwargs)
    assert counts["terminated"] > 0 and counts["truncated"] > 0
    assert counts["saturated"] > 0


def test_the_lockstep_fails_on_a_batched_env_that_differs():
    # The comparison itself: a batched env on another path, or with another reward, is caught.
    actions = [np.full((2, 1), 0.3, np.float32)] * 5
    for batched_kwargs, match in (({"path": "circle"}, "pose"), ({"wheel_penalty": 5.0}, "reward")):
        venv = OMRPathFollowVectorEnv(num_envs=2, autoreset_mode="same-step", **batched_kwargs)
        with pytest.raises(AssertionError, match=match):
            lockstep(venv, lambda i: gym.make(ENV_ID), actions, seed=0, keys=KEYS)


def test_lockstep_random_paths():
    # path="random": every sub-env draws its own curve at each reset from its own generator.
    counts = _lockstep(3, 90, path="random", observation="extended", max_episode_steps=30)
    assert counts["truncated"] > 0


def test_lockstep_full_episode_default_time_limit():
    counts = _lockstep(2, 1201, seed=7)
    assert counts["truncated"] == 2


def test_per_env_paths_match_single_envs():
    specs = ["eight", "circle", "random", "eight"]
    venv = OMRPathFollowVectorEnv(
        num_envs=4, paths=specs, observation="extended", max_episode_steps=25, autoreset_mode="same-step"
    )
    singles = [gym.make(ENV_ID, path=p, observation="extended", max_episode_steps=25) for p in specs]
    obs, _ = venv.reset(seed=5)
    assert venv.paths[0] is venv.paths[3]  # shared, evaluated as one group
    expected = [env.reset(seed=5 + i)[0] for i, env in enumerate(singles)]
    np.testing.assert_allclose(obs, np.stack(expected), rtol=0, atol=1e-12)
    actions = np.full((4, 1), 0.3, dtype=np.float32)
    for _ in range(60):
        obs, rewards, terminated, truncated, _ = venv.step(actions)
        for i, env in enumerate(singles):
            o, r, te, tr, _ = env.step(actions[i])
            if te or tr:
                o, _ = env.reset()
            np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-12)
            assert rewards[i] == pytest.approx(r, rel=0, abs=1e-12)


def test_make_vec_returns_the_batched_env_with_its_autoreset_mode():
    venv = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    assert isinstance(venv.unwrapped, OMRPathFollowVectorEnv)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP  # Gymnasium's default
    assert venv.unwrapped.max_episode_steps == omr_gym.EPISODE_STEPS
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (3, 3) and obs.dtype == np.float32
    assert venv.single_observation_space.contains(obs[0])
    assert venv.observation_space.contains(obs)


def test_scenario_option_and_reset_mask():
    venv = OMRPathFollowVectorEnv(num_envs=3)
    single = gym.make(ENV_ID)
    obs, _ = venv.reset(seed=1, options={"scenario": "paper"})
    o, _ = single.reset(options={"scenario": "paper"})
    np.testing.assert_allclose(obs, np.stack([o] * 3), atol=1e-12)
    venv.step(np.full((3, 1), 0.2))
    mask = np.array([False, True, False])
    before = venv.state
    obs, infos = venv.reset(options={"scenario": "paper", "reset_mask": mask})
    np.testing.assert_allclose(obs[1], o, atol=1e-12)
    np.testing.assert_array_equal(venv.state[[0, 2]], before[[0, 2]])
    np.testing.assert_array_equal(infos["_s"], mask)


@pytest.mark.parametrize(
    ("kwargs", "actions", "match"),
    [
        ({"num_envs": 0}, None, "num_envs"),
        ({"num_envs": 2, "paths": ["eight"]}, None, "one spec per sub-env"),
        ({"num_envs": 2, "observation": "pixels"}, None, "observation"),
        ({"num_envs": 2}, np.zeros((3, 1)), "shape"),
        ({"num_envs": 2}, np.array([[0.1], [np.nan]]), "finite"),
    ],
)
def test_errors(kwargs, actions, match):
    with pytest.raises(ValueError, match=match):
        venv = OMRPathFollowVectorEnv(**kwargs)
        venv.reset(seed=0)
        venv.step(actions)


def test_sb3_adapter_matches_dummy_vec_env():
    from stable_baselines3.common.env_checker import check_env  # noqa: F401  (import check)
    from stable_baselines3.common.vec_env import DummyVecEnv

    n, max_steps = 3, 20
    adapter = SB3VecEnv(
        OMRPathFollowVectorEnv(num_envs=n, max_distance=0.6, max_episode_steps=max_steps), info_keys=("saturated", "s")
    )
    dummy = DummyVecEnv([lambda: gym.make(ENV_ID, max_distance=0.6, max_episode_steps=max_steps)] * n)
    assert adapter.num_envs == n
    assert adapter.observation_space == dummy.observation_space
    assert adapter.action_space == dummy.action_space
    adapter.seed(11)
    dummy.seed(11)
    np.testing.assert_allclose(adapter.reset(), dummy.reset(), atol=1e-12)
    rng = np.random.default_rng(3)
    ends = {"terminal": 0, "truncated": 0}
    for _ in range(60):
        actions = rng.uniform(0.0, 0.4, size=(n, 1)).astype(np.float32)
        obs_a, rew_a, done_a, infos_a = adapter.step(actions)
        obs_d, rew_d, done_d, infos_d = dummy.step(actions)
        assert obs_a.shape == (n, 3) and rew_a.dtype == np.float32 and done_a.dtype == bool
        np.testing.assert_allclose(obs_a, obs_d, atol=1e-12)
        np.testing.assert_allclose(rew_a, rew_d, atol=1e-6)
        np.testing.assert_array_equal(done_a, done_d)
        for ia, id_ in zip(infos_a, infos_d, strict=True):
            assert ia["saturated"] == id_["saturated"]
            assert ia["s"] == pytest.approx(id_["s"], abs=1e-12)
            assert ("terminal_observation" in ia) == ("terminal_observation" in id_)
            if "terminal_observation" in ia:
                np.testing.assert_allclose(ia["terminal_observation"], id_["terminal_observation"], atol=1e-12)
                assert ia["TimeLimit.truncated"] == id_["TimeLimit.truncated"]
                ends["truncated" if ia["TimeLimit.truncated"] else "terminal"] += 1
    assert ends["terminal"] > 0 and ends["truncated"] > 0
    assert adapter.get_attr("config")[0] is adapter.venv.config
    assert adapter.get_attr("path", [1])[0] is adapter.venv.paths[1]
    assert adapter.env_is_wrapped(gym.Wrapper) == [False] * n


# The untrained policy stands still at first (the point of the test), and the env says so.
@pytest.mark.filterwarnings("ignore:.*u_R has been at most a thousandth of u_ref for 100 steps")
def test_sb3_ppo_learns_through_the_adapter():
    # PPO through SB3VecEnv must improve the policy measurably: the deterministic policy's
    # mean return over a fixed set of starts (seeded resets), before and after a small
    # budget.  The untrained policy's mean is ~0 m/s, clipped to the Box(0, 0.4) bound, so
    # the robot stands still; learning has to move the mean up into the box.  The budget
    # (2048 steps, lr 1e-3, 10 epochs) improves the return by 22-51 % over seeds 0-3; the
    # test asks for 10 %.
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.evaluation import evaluate_policy

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # a tiny MLP: threads only contend (6x slower on a busy 2-core machine)
    try:
        _ppo_improves_the_return(PPO, evaluate_policy)
    finally:
        torch.set_num_threads(threads)


def _ppo_improves_the_return(PPO, evaluate_policy):
    def make():  # SB3VecEnv records episodes as Monitor does: no VecMonitor
        return SB3VecEnv(OMRPathFollowVectorEnv(num_envs=8, max_episode_steps=50))

    env, evaluation = make(), make()
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=128, n_epochs=10, learning_rate=1e-3, seed=0, device="cpu")

    def mean_return() -> float:
        evaluation.seed(1000)  # the same 16 starts every time
        mean, _ = evaluate_policy(model, evaluation, n_eval_episodes=16, deterministic=True)
        return float(mean)

    before = mean_return()
    model.learn(total_timesteps=2048)
    after = mean_return()
    assert np.all(np.isfinite(model.rollout_buffer.returns))
    assert np.isfinite(before) and before < 0
    assert after > before + 0.1 * abs(before), (before, after)
    action, _ = model.predict(env.reset(), deterministic=True)
    assert action.shape == (8, 1)


def test_the_slots_an_info_mask_leaves_out_hold_what_the_sync_env_puts_there():
    """Zeros (False for booleans) in numeric arrays and None in object arrays, not stale values.

    A partial reset of sub-env 0 staggers the episodes; at the step where sub-envs 1 and 2
    are reset (next-step autoreset, their 6 steps done) their infos have only the reset keys,
    so the step keys' masks leave slots 1 and 2 out, and the reset keys' masks slot 0:
    Gymnasium's ``SyncVectorEnv`` fills those slots with its empty value, and a sum over an
    array without its mask must not count them.
    """
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", max_episode_steps=6)
    action = np.full((3, 1), 0.35, np.float32)  # fast enough to command wheels over q_max
    envs.reset(seed=0)
    for _ in range(3):
        envs.step(action)
    envs.reset(options={"reset_mask": np.array([True, False, False])})
    partial = {}
    for _ in range(6):
        info = envs.step(action)[4]
        partial = {key: info["_" + key] for key in info if "_" + key in info and not info["_" + key].all()}
        if partial:
            break
    assert {"cost", "wheel_speeds_commanded", "saturated", "path"} <= set(partial)
    for key, mask in partial.items():
        left_out = info[key][~mask]
        if info[key].dtype == object:
            assert all(value is None for value in left_out), key
        else:
            assert not np.any(left_out), key
    assert partial["cost"].tolist() == [True, False, False] and partial["path"].tolist() == [False, True, True]


def _snapshot(value):
    """A deep copy of a step's or reset's outputs (arrays copied, dicts rebuilt, Path objects kept)."""
    if isinstance(value, dict):
        return {k: _snapshot(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(_snapshot(v) for v in value)
    return value.copy() if isinstance(value, np.ndarray) else value


def _assert_same(before, after, where=""):
    if isinstance(before, dict):
        assert before.keys() == after.keys(), where
        for key in before:
            _assert_same(before[key], after[key], f"{where}/{key}")
    elif isinstance(before, tuple):
        for i, (b, a) in enumerate(zip(before, after, strict=True)):
            _assert_same(b, a, f"{where}[{i}]")
    elif isinstance(before, np.ndarray) and before.dtype != object:
        np.testing.assert_array_equal(after, before, err_msg=where)


@pytest.mark.parametrize("mode", ["next-step", "same-step"])
@pytest.mark.parametrize("paths", [None, ["eight", "circle", "eight", "random"]])
def test_returned_observations_and_infos_do_not_change_when_later_steps_reset_sub_envs(mode, paths):
    # The env hands out its own arrays (the observation, the feasible speed, the episode
    # ends) without copying them at every step; a later reset of some sub-envs must not write into them.
    venv = OMRPathFollowVectorEnv(num_envs=4, paths=paths, max_episode_steps=7, autoreset_mode=mode)
    outputs = [venv.reset(seed=5)]
    kept = [_snapshot(outputs[0])]
    rng = np.random.default_rng(0)
    for k in range(30):
        if k % 9 == 4:  # some sub-envs reset by hand between the steps
            out = venv.reset(options={"reset_mask": np.array([True, False, False, True])})
        else:
            out = venv.step(rng.uniform(0.0, 0.4, size=(4, 1)))
        outputs.append(out)
        kept.append(_snapshot(out))
    for i, (out, copy) in enumerate(zip(outputs, kept, strict=True)):
        _assert_same(copy, out, f"call {i}")
    steps = [out for out in outputs if len(out) == 5]
    assert any(out[2].any() or out[3].any() for out in steps)  # sub-envs did end and reset in between


def test_writing_into_a_returned_observation_or_info_does_not_move_the_robots():
    # What the env hands out is the caller's: an in-place edit (a user's normalisation, a
    # wrapper's offset) must not reach the state the next step starts from.
    edited, untouched = (OMRPathFollowVectorEnv(num_envs=3, max_episode_steps=50) for _ in range(2))
    outs = [env.reset(seed=2) for env in (edited, untouched)]
    actions = np.random.default_rng(1).uniform(0.0, 0.4, size=(20, 3, 1))
    for a in actions:
        obs, info = outs[0][0], outs[0][-1]
        obs += 1.0
        info["s"] += 1.0
        info["max_feasible_speed"] *= 0.0
        outs = [env.step(a) for env in (edited, untouched)]
        np.testing.assert_array_equal(outs[0][0], outs[1][0])
        np.testing.assert_array_equal(outs[0][-1]["s"], outs[1][-1]["s"])
        np.testing.assert_array_equal(outs[0][1], outs[1][1])
