"""agents.policy: what PolicyAgent.load refuses (and how it says so), acting, the guard, save_policy."""

from __future__ import annotations

import dataclasses
import json
import os
import stat
import zipfile
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.spaces import Discrete

import omr_gym  # noqa: F401  (registers the env)
from agents.model_files import METADATA_NAME, read_metadata, write_metadata
from agents.policy import PolicyAgent, save_policy
from omr_gym.guard import GUARD_MARGIN

ROOT = Path(__file__).resolve().parents[1]


def tiny(**extra):
    """Tiny-net policy kwargs (a fresh dict: SB3 off-policy algorithms write into the one they get)."""
    return {"net_arch": [8], **extra}


def _ppo(env, **policy_kwargs):
    from stable_baselines3 import PPO

    use_sde = policy_kwargs.pop("use_sde", False)
    return PPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=64,
        policy_kwargs=tiny(**policy_kwargs),
        use_sde=use_sde,
        seed=0,
        device="cpu",
    )


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """Tiny models of this env and of others, saved with and without metadata."""
    from stable_baselines3 import A2C, DQN, SAC

    folder = tmp_path_factory.mktemp("models")
    omr = gym.make("OMRPathFollow-v0", observation="extended")
    paths = {
        "ppo": save_policy(_ppo(omr), folder / "ppo.zip", "extended", guard=True, stage="test"),
        "a2c": save_policy(
            A2C("MlpPolicy", omr, policy_kwargs=tiny(), device="cpu"), folder / "a2c.zip", "extended", True
        ),
    }
    sac = SAC("MlpPolicy", omr, policy_kwargs=tiny(), buffer_size=100, device="cpu")
    for name, model in {
        "sac": sac,
        "cartpole": _ppo(gym.make("CartPole-v1")),
        "dqn": DQN("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=tiny(), buffer_size=100, device="cpu"),
        "errors": _ppo(gym.make("OMRPathFollow-v0")),
    }.items():
        model.save(str(folder / f"{name}.zip"))
        paths[name] = folder / f"{name}.zip"
    paths["pendulum"] = folder / "pendulum.zip"  # stamped as the old save_model stamped anything
    _ppo(gym.make("Pendulum-v1")).save(str(paths["pendulum"]))
    write_metadata(paths["pendulum"], {"observation": "errors", "guard": False, "env_id": "OMRPathFollow-v0"})
    paths["plain_extended"] = folder / "plain_extended.zip"
    _ppo(omr).save(str(paths["plain_extended"]))
    paths["plain_pendulum"] = folder / "plain_pendulum.zip"
    _ppo(gym.make("Pendulum-v1")).save(str(paths["plain_pendulum"]))
    return paths


def _restamp(path: Path, tmp_path: Path, **changes) -> Path:
    """A copy of ``path`` whose metadata has ``changes`` (None removes a key)."""
    copy = tmp_path / f"restamped_{path.name}"
    copy.write_bytes(path.read_bytes())
    metadata = read_metadata(copy)
    metadata.update(changes)
    write_metadata(copy, {k: v for k, v in metadata.items() if v is not None})
    return copy


# ---------------------------------------------------------------- refused zips


@pytest.mark.parametrize(
    ("name", "match"),
    [
        ("dqn", r"unsupported algorithm DQN: PolicyAgent supports A2C, ARS, CrossQ, DDPG, PPO, RecurrentPPO"),
        ("pendulum", r"action space is \[-2, 2\], not u_R in \[0, 0\.4\] m/s"),
        ("plain_pendulum", r"action space is \[-2, 2\], not u_R in \[0, 0\.4\] m/s"),
        ("cartpole", r"observation space has 4 values, not 3 \('errors'\), 10 \('extended'\) or 11 to 33"),
    ],
)
def test_load_refuses_a_zip_of_another_algorithm_or_env(saved, name, match):
    with pytest.raises(ValueError, match=match):
        PolicyAgent.load(saved[name])
    with pytest.raises(ValueError, match=match):  # also when the caller says what the variant is
        PolicyAgent.load(saved[name], observation="errors")


def test_load_refuses_a_discrete_action_space(saved, tmp_path):
    from stable_baselines3 import PPO

    env = gym.make("OMRPathFollow-v0")
    model = PPO("MlpPolicy", gym.make("CartPole-v1"), n_steps=64, batch_size=64, policy_kwargs=tiny(), device="cpu")
    model.observation_space = env.observation_space  # a 3-value observation, a Discrete(2) action
    with pytest.raises(ValueError, match=r"action space is Discrete\(2\), not a Box of shape \(1,\)"):
        PolicyAgent(model, "errors")


def test_load_refuses_metadata_that_contradicts_the_model(saved, tmp_path):
    with pytest.raises(
        ValueError,
        match=r"says observation='errors' \(3 values\) but the policy's observation space "
        r"has 10: pass observation='extended'",
    ):
        PolicyAgent.load(_restamp(saved["ppo"], tmp_path, observation="errors"))
    with pytest.raises(ValueError, match=r"observation= says observation='errors' \(3 values\)"):
        PolicyAgent.load(saved["ppo"], observation="errors")
    with pytest.raises(ValueError, match=r"action space is \[0, 0\.4\], not u_R in \[0, 0\.3\] m/s"):
        PolicyAgent.load(_restamp(saved["ppo"], tmp_path, u_max=0.3))
    with pytest.raises(ValueError, match=r"trained on 'CartPole-v1', not OMRPathFollow-v0"):
        PolicyAgent.load(_restamp(saved["ppo"], tmp_path, env_id="CartPole-v1"))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"guard": 1}, r"the metadata's guard must be True or False, got 1"),
        ({"guard": "yes"}, r"the metadata's guard must be True or False"),
        ({"observation": True}, r"bad observation in omr_gym\.json: unknown observation True; valid choices: 'errors'"),
        ({"u_max": True}, r"the metadata's u_max must be a number, got True"),
        ({"u_max": -0.4}, r"the metadata's u_max must be positive, got -0\.4"),
    ],
)
def test_load_refuses_bad_metadata_values_and_booleans_as_numbers(saved, tmp_path, changes, match):
    with pytest.raises(ValueError, match=match):
        PolicyAgent.load(_restamp(saved["ppo"], tmp_path, **changes))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"guard": 1}, r"guard must be True or False, got 1"),
        ({"observation": "full"}, r"unknown observation 'full'; valid choices: 'errors', 'extended'"),
        ({"u_max": True}, r"u_max must be a number, got True"),
        ({"u_max": float("nan")}, r"u_max must be finite, got nan"),
    ],
)
def test_load_refuses_bad_arguments(saved, kwargs, match):
    with pytest.raises(ValueError, match=match):
        PolicyAgent.load(saved["ppo"], **kwargs)


def test_load_refuses_files_that_are_not_sb3_zips(tmp_path):
    (tmp_path / "text.zip").write_text("not a zip")
    with pytest.raises(ValueError, match=r"is not a zip file"):
        PolicyAgent.load(tmp_path / "text.zip")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(ValueError, match=r"has no 'data' member: it is not a Stable-Baselines3 save"):
        PolicyAgent.load(tmp_path / "other.zip")
    with pytest.raises(FileNotFoundError, match=r"no model file"):
        PolicyAgent.load(tmp_path / "missing.zip")


# ---------------------------------------------------------------- plain SB3 checkpoints


def test_a_plain_checkpoint_is_read_off_its_observation_space(saved):
    agent = PolicyAgent.load(saved["plain_extended"])
    assert agent.observation == "extended" and not agent.guard and agent.metadata == {}
    assert PolicyAgent.load(saved["errors"]).observation == "errors"
    with pytest.raises(ValueError, match=r"observation= says observation='errors' \(3 values\) .* has 10"):
        PolicyAgent.load(saved["plain_extended"], observation="errors")


def test_a_plain_checkpoint_loads_with_observation_and_matches_sb3(saved):
    from stable_baselines3 import PPO

    agent = PolicyAgent.load(saved["plain_extended"], observation="extended")
    assert agent.observation == "extended" and not agent.guard and agent.metadata == {}
    assert PolicyAgent.load(saved["plain_extended"], observation="extended", guard=True).guard
    model = PPO.load(str(saved["plain_extended"]), device="cpu")
    env = gym.make("OMRPathFollow-v0", observation="extended")
    obs, info = env.reset(seed=3)
    for _ in range(10):
        expected, _ = model.predict(obs, deterministic=True)
        assert agent.act(obs, info) == pytest.approx(float(expected[0]), abs=1e-5)
        obs, _, _, _, info = env.step(agent.act(obs, info))


def test_missing_observation_in_the_metadata_is_inferred_from_the_space(saved, tmp_path):
    agent = PolicyAgent.load(_restamp(saved["ppo"], tmp_path, observation=None))
    assert agent.observation == "extended" and agent.guard


# ---------------------------------------------------------------- the env check


def test_check_env_names_the_observation_mismatch(saved):
    agent = PolicyAgent.load(saved["ppo"])
    agent.check_env(gym.make("OMRPathFollow-v0", observation="extended"))
    match = (
        r"the policy expects the 'extended' observation \(10 values\) but the env gives 3: "
        r"build the env with observation='extended'"
    )
    with pytest.raises(ValueError, match=match):
        agent.check_env(gym.make("OMRPathFollow-v0"))
    with pytest.raises(ValueError, match=match):
        PolicyAgent.load(saved["ppo"], env=gym.make("OMRPathFollow-v0"))


def test_check_env_names_the_action_and_env_mismatch(saved):
    agent = PolicyAgent.load(saved["ppo"])
    with pytest.raises(
        ValueError,
        match=r"the env's action space is \[0, 0\.3\], not u_R in \[0, 0\.4\] m/s "
        r"\(the policy's\): build the env with u_max=0\.4",
    ):
        agent.check_env(gym.make("OMRPathFollow-v0", observation="extended", u_max=0.3))
    with pytest.raises(ValueError, match=r"trained on OMRPathFollow-v0, not Pendulum-v1"):
        agent.check_env(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match=r"the env's observation space is Discrete\(3\), not a 1-D Box"):
        agent.check_env(SimpleNamespace(observation_space=Discrete(3), action_space=Discrete(2), spec=None))


# ---------------------------------------------------------------- acting and the guard


@pytest.mark.parametrize("name", ["ppo_omr.zip", "bc_omr.zip"])
def test_the_shipped_models_load_and_act_within_the_limit(name):
    agent = PolicyAgent.load(ROOT / "models" / name)
    assert agent.observation == "extended" and agent.guard
    env = gym.make("OMRPathFollow-v0", observation=agent.observation)
    agent.check_env(env)
    obs, info = env.reset(seed=0)
    agent.reset()
    for _ in range(50):
        u = agent.act(obs, info)
        assert isinstance(u, float) and 0.0 <= u <= min(agent.u_max, info["max_feasible_speed"])
        assert float(np.float32(u)) <= info["max_feasible_speed"]
        obs, _, terminated, truncated, info = env.step(u)
        assert not (terminated or truncated)


@pytest.mark.parametrize(
    "observation",
    [
        [np.nan] * 10,
        [0.0] * 9 + [np.inf],
        [0.0] * 3,
        np.zeros((1, 10)),
        ["a"] * 10,
        [True] + [0.0] * 9,
        np.zeros(10, dtype=bool),
    ],
)
def test_bad_observations_are_refused(saved, observation):
    agent = PolicyAgent.load(saved["ppo"])
    info = {"max_feasible_speed": 0.3}
    with pytest.raises(ValueError, match=r"observation"):
        agent.act(observation, info)
    with pytest.raises(ValueError, match=r"observation"):
        agent.action(observation)


def test_observation_errors_name_the_problem(saved):
    agent = PolicyAgent.load(saved["ppo"])
    with pytest.raises(ValueError, match=r"the observation is not finite"):
        agent.action(np.full(10, np.nan))
    with pytest.raises(ValueError, match=r"has shape \(3,\), but the 'extended' policy takes \(10,\)"):
        agent.action(np.zeros(3))
    with pytest.raises(ValueError, match=r"holds a boolean"):
        agent.action([False] * 10)


@pytest.mark.parametrize(
    ("info", "match"),
    [
        ({}, r'the guard needs info\["max_feasible_speed"\]'),
        ({"max_feasible_speed": float("nan")}, r'info\["max_feasible_speed"\] must be finite, got nan'),
        ({"max_feasible_speed": float("inf")}, r'info\["max_feasible_speed"\] must be finite, got inf'),
        ({"max_feasible_speed": 0.0}, r'info\["max_feasible_speed"\] must be positive, got 0\.0'),
        ({"max_feasible_speed": True}, r'info\["max_feasible_speed"\] must be a number, got True'),
        ({"max_feasible_speed": "0.2"}, r'info\["max_feasible_speed"\] must be a number, got \'0\.2\''),
    ],
)
def test_the_guard_refuses_a_bad_limit(saved, info, match):
    agent = PolicyAgent.load(saved["ppo"])
    with pytest.raises(ValueError, match=match):
        agent.act(np.zeros(10), info)
    raw = PolicyAgent.load(saved["ppo"], guard=False)
    assert raw.act(np.zeros(10), info) == raw.action(np.zeros(10))  # no guard, no limit needed


def test_a_guarded_action_stays_feasible_after_the_float32_cast(saved):
    agent = PolicyAgent.load(saved["ppo"])
    rng = np.random.default_rng(0)
    for limit in [*rng.uniform(1e-4, 0.4, 200), 0.1 + 1e-9, 1e-6]:
        u = agent.act(np.zeros(10), {"max_feasible_speed": float(limit)})
        assert float(np.float32(u)) <= limit
        assert u == pytest.approx(min(agent.action(np.zeros(10)), (1 - GUARD_MARGIN) * limit))
    u = PolicyAgent.load(ROOT / "models" / "ppo_omr.zip").act(np.zeros(10), {"max_feasible_speed": 1e-3})
    assert u == (1 - GUARD_MARGIN) * 1e-3


def test_a_live_model_is_checked_too(saved):
    from stable_baselines3 import DQN

    env = gym.make("OMRPathFollow-v0", observation="extended")
    with pytest.raises(ValueError, match=r"unsupported algorithm DQN"):
        PolicyAgent(DQN("MlpPolicy", gym.make("CartPole-v1"), policy_kwargs=tiny(), device="cpu"), "errors")
    model = _ppo(env)
    with pytest.raises(
        ValueError, match=r"observation='errors' takes 3 values but the policy's observation space has 10"
    ):
        PolicyAgent(model, "errors")
    with pytest.raises(ValueError, match=r"guard must be True or False"):
        PolicyAgent(model, "extended", guard=0)
    assert PolicyAgent(model, "extended", True).guard


def test_a_network_the_numpy_copy_cannot_reproduce_is_refused(monkeypatch):
    import torch

    from agents import loading

    env = gym.make("OMRPathFollow-v0", observation="extended")
    model = _ppo(env)
    with torch.no_grad():
        model.policy.action_net.weight[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"the policy's weights are not all finite"):
        PolicyAgent(model, "extended")
    with pytest.raises(ValueError, match=r"squash_output=True is not supported"):
        PolicyAgent(_ppo(env, use_sde=True, squash_output=True), "extended")
    shifted = dataclasses.replace(loading.ALGORITHMS["PPO"], reference=lambda model, obs: np.ones((len(obs), 1)))
    monkeypatch.setitem(loading.ALGORITHMS, "PPO", shifted)
    with pytest.raises(ValueError, match=r"does not reproduce the library's deterministic actions"):
        PolicyAgent(_ppo(env), "extended")


# ---------------------------------------------------------------- saving


def test_save_policy_stamps_the_metadata_atomically(saved, tmp_path):
    metadata = read_metadata(saved["ppo"])
    assert metadata == {
        "env_id": "OMRPathFollow-v0",
        "observation": "extended",
        "guard": True,
        "algorithm": "PPO",
        "u_max": pytest.approx(0.4),
        "stage": "test",
    }
    model = _ppo(gym.make("OMRPathFollow-v0"))
    path = save_policy(model, tmp_path / "sub" / "m.zip", "errors", guard=False, args={"seed": 0})
    assert path == tmp_path / "sub" / "m.zip" and sorted(os.listdir(path.parent)) == ["m.zip"]
    assert json.loads(zipfile.ZipFile(path).read(METADATA_NAME))["args"] == {"seed": 0}
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    agent = PolicyAgent.load(path)
    assert agent.observation == "errors" and not agent.guard


def test_save_policy_refuses_bad_arguments_and_leaves_nothing_behind(tmp_path):
    model = _ppo(gym.make("OMRPathFollow-v0"))
    with pytest.raises(ValueError, match=r"guard must be True or False, got 1"):
        save_policy(model, tmp_path / "m.zip", "errors", guard=1)
    with pytest.raises(ValueError, match=r"unknown observation 'full'; valid choices"):
        save_policy(model, tmp_path / "m.zip", "full", guard=True)
    with pytest.raises(
        ValueError, match=r"observation='extended' takes 10 values but the policy's observation space has 3"
    ):
        save_policy(model, tmp_path / "m.zip", "extended", guard=True)
    with pytest.raises(ValueError, match=r"action space is \[-2, 2\], not u_R in \[0, 2\] m/s"):
        save_policy(_ppo(gym.make("Pendulum-v1")), tmp_path / "m.zip", "errors", guard=True)
    with pytest.raises(ValueError, match=r"save_policy records algorithm='PPO' from the model"):
        save_policy(model, tmp_path / "m.zip", "errors", guard=True, algorithm="SAC")

    class Broken:
        observation_space, action_space = model.observation_space, model.action_space

        def save(self, path):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        save_policy(Broken(), tmp_path / "m.zip", "errors", guard=True)
    assert os.listdir(tmp_path) == []


def test_check_env_reads_a_vector_env_s_single_spaces(saved):
    agent = PolicyAgent.load(saved["ppo"])
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("OMRPathFollow-v0", observation="extended")] * 2)
    agent.check_env(envs)
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("OMRPathFollow-v0")] * 2)
    with pytest.raises(ValueError, match=r"expects the 'extended' observation \(10 values\) but the env gives 3"):
        agent.check_env(envs)


# ---------------------------------------------------------------- SAC, TD3 and the unit action scale


@pytest.mark.parametrize("algo", ["PPO", "SAC", "TD3"])
@pytest.mark.parametrize("scale", ["physical", "unit"])
def test_sac_td3_and_unit_scaled_policies_act_as_sb3_predicts(algo, scale, tmp_path):
    """u_R in m/s from the NumPy copy = SB3's deterministic predict mapped onto u_R, on either scale."""
    import stable_baselines3 as sb3

    from omr_gym.observation import speed_from_action

    env = gym.make("OMRPathFollow-v0", observation="extended", action_scale=scale)
    extra = {"n_steps": 64, "batch_size": 64} if algo == "PPO" else {"buffer_size": 100}
    model = getattr(sb3, algo)("MlpPolicy", env, policy_kwargs={"net_arch": [16, 16]}, seed=0, device="cpu", **extra)
    model.save(str(tmp_path / "m.zip"))
    agent = PolicyAgent.load(tmp_path / "m.zip", observation="extended")
    assert agent.action_scale == scale
    rng = np.random.default_rng(3)
    for obs in rng.uniform(-1.0, 1.0, (16, 10)).astype(np.float32):
        theirs = float(speed_from_action(env.unwrapped.config, model.predict(obs, deterministic=True)[0][0]))
        assert agent.action(obs) == pytest.approx(theirs, abs=1e-6)
        assert 0.0 <= agent.action(obs) <= 0.4
    for other in ("physical", "unit"):  # rollout maps u_R onto either env's action
        agent.check_env(gym.make("OMRPathFollow-v0", observation="extended", action_scale=other))
    with pytest.raises(ValueError, match=r"the env's u_max is 0\.3 m/s, not 0\.4"):
        agent.check_env(gym.make("OMRPathFollow-v0", observation="extended", action_scale="unit", u_max=0.3))
