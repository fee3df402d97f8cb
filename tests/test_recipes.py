"""The shipped recipes read for Stable-Baselines3 (``omr_gym.hyperparams.sb3``), against rl-zoo3's reading.

rl-zoo3's ``ExperimentManager`` reads the same YAML files: every recipe must give the same
hyperparameters, the same initial model and the same training env through :func:`sb3` as
through rl-zoo3.  Also the README's training snippet (``benchmarks/readme_snippet.py`` runs
it as printed).
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from omr_gym import ENV_ID
from omr_gym.guard import WheelLimitGuard
from omr_gym.hyperparams import algorithm, recipe, recipes, sb3

ROOT = Path(__file__).resolve().parents[1]
PROGRESS = (1.0, 0.75, 0.5, 0.1, 0.0)


def _zoo_read(file: Path, algo: str, tmp_path: Path) -> dict:
    """rl-zoo3's reading of ``file``: what its ExperimentManager passes to the model and the envs."""
    pytest.importorskip("rl_zoo3", reason="the zoo extra is not installed (pip install -e .[zoo])")
    from rl_zoo3.exp_manager import ExperimentManager

    manager = ExperimentManager(
        argparse.Namespace(), algo, ENV_ID, str(tmp_path), eval_freq=-1, seed=0, device="cpu", config=str(file),
        verbose=0,
    )  # fmt: skip
    hyperparams, saved = manager.read_hyperparameters()
    hyperparams, manager.env_wrapper, _, manager.vec_env_wrapper = manager._preprocess_hyperparams(hyperparams)
    env = manager.create_envs(manager.n_envs, no_log=True)  # as setup_experiment creates them
    hyperparams = manager._preprocess_action_noise(hyperparams, saved, env)
    return {
        "manager": manager,
        "model_kwargs": hyperparams,
        "env": env,
        "normalize": dict(manager.normalize_kwargs) if manager.normalize else None,
    }


def _same_value(ours, theirs):
    """Equal hyperparameter values: schedules called along the training, noise by its parameters."""
    if hasattr(theirs, "_sigma"):  # SB3's action noise
        assert type(ours) is type(theirs)
        assert np.array_equal(ours._mu, theirs._mu) and np.array_equal(ours._sigma, theirs._sigma)
    elif callable(theirs) and not isinstance(theirs, type):  # a schedule
        assert callable(ours) and not isinstance(ours, type), (ours, theirs)
        assert [ours(p) for p in PROGRESS] == [theirs(p) for p in PROGRESS], (ours, theirs)
    else:
        assert ours == theirs and type(ours) is type(theirs), (ours, theirs)


def _guard_recipe(tmp_path: Path, **extra) -> Path:
    """The PPO recipe's entry plus an ``env_wrapper``, as another recipe file would add one."""
    import yaml

    entry = yaml.safe_load(recipe("ppo").read_text())[ENV_ID]
    path = tmp_path / "ppo_guarded.yml"
    path.write_text(yaml.safe_dump({ENV_ID: {**entry, "env_wrapper": "omr_gym.guard.WheelLimitGuard", **extra}}))
    return path


def test_importing_the_recipes_loads_neither_yaml_torch_nor_sb3():
    code = (
        "import sys, omr_gym.hyperparams as h\n"
        "assert h.recipes() and h.recipe('ppo').is_file()\n"
        "heavy = [m for m in ('yaml', 'torch', 'stable_baselines3') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_every_shipped_algorithm_has_a_recipe():
    assert {"ppo", "sac"} <= set(recipes())


def test_td3_is_no_shipped_recipe_and_asking_for_it_names_the_shipped_ones():
    # TD3 parked on held-out starts in every seed (docs/baselines.md): its recipe left the set.
    assert not any(name.startswith("td3") for name in recipes())
    shipped = ", ".join(recipes())
    for call in (sb3, recipe, algorithm):
        with pytest.raises(ValueError, match=f"^no shipped recipe for 'td3'; shipped: {shipped}$"):
            call("td3")


@pytest.mark.parametrize("name", recipes())
def test_sb3_reads_each_recipe_as_rl_zoo3_does(name, tmp_path):
    ours = sb3(name)
    zoo = _zoo_read(recipe(name), ours.algo, tmp_path)
    manager = zoo["manager"]
    assert ours.file == recipe(name) and ours.name == name
    assert (ours.n_envs, ours.n_timesteps) == (manager.n_envs, manager.n_timesteps)
    assert dict(ours.env_kwargs) == manager.env_kwargs
    assert ours.normalize == zoo["normalize"]
    kwargs = ours.model_kwargs
    assert sorted(kwargs) == sorted(zoo["model_kwargs"])
    for key, theirs in zoo["model_kwargs"].items():
        _same_value(kwargs[key], theirs)
    assert ours.algorithm is __import__("rl_zoo3").ALGOS[ours.algo]
    # Each access builds new schedule and noise objects (one recipe, independent models).
    assert kwargs is not ours.model_kwargs


def test_the_ppo_recipe_decays_its_learning_rate_to_zero_and_names_real_classes():
    from torch import nn

    kwargs = sb3("ppo").model_kwargs
    assert kwargs["learning_rate"](1.0) == pytest.approx(3e-4) and kwargs["learning_rate"](0.0) == 0.0
    assert kwargs["learning_rate"](0.25) == pytest.approx(0.25 * 3e-4)
    assert kwargs["clip_range"](0.3) == 0.2  # a number is a constant
    assert kwargs["policy_kwargs"]["activation_fn"] is nn.Tanh
    assert sb3("ppo").normalize == {"norm_obs": False, "norm_reward": True, "gamma": 0.99}


@pytest.mark.slow
@pytest.mark.parametrize("name", recipes())
def test_the_model_sb3_builds_is_rl_zoo3s_model(name, tmp_path):
    """Same seed, same recipe: the same network weights, settings and normalisation as rl_zoo3.train's."""
    pytest.importorskip("rl_zoo3", reason="the zoo extra is not installed (pip install -e .[zoo])")
    import torch

    from harness.zoo import untrained_model

    ours = sb3(name)
    theirs = untrained_model(ours.name, seed=3, log_folder=tmp_path)  # the recipe itself, not its algorithm's
    model = ours.algorithm(env=ours.make_env(seed=3), seed=3, device="cpu", **ours.model_kwargs)
    mine, zoo = model.policy.state_dict(), theirs.policy.state_dict()
    assert list(mine) == list(zoo)
    assert all(torch.equal(mine[k], zoo[k]) for k in mine)
    for attribute in ("gamma", "n_steps", "batch_size", "n_epochs", "gae_lambda", "ent_coef", "buffer_size",
                      "learning_starts", "tau", "gradient_steps", "train_freq", "n_envs"):  # fmt: skip
        assert getattr(model, attribute, None) == getattr(theirs, attribute, None), attribute
    assert [model.lr_schedule(p) for p in PROGRESS] == [theirs.lr_schedule(p) for p in PROGRESS]
    norm, zoo_norm = model.get_vec_normalize_env(), theirs.get_vec_normalize_env()
    assert (norm is None) == (zoo_norm is None)
    if norm is not None:
        for attribute in ("norm_obs", "norm_reward", "gamma", "clip_obs", "clip_reward", "epsilon"):
            assert getattr(norm, attribute) == getattr(zoo_norm, attribute), attribute


def _lockstep(ours, theirs, steps: int, seed: int = 0) -> tuple[int, int]:
    """Step two VecEnvs with the same random actions; assert equal steps; (episodes ended, steps)."""
    rng = np.random.default_rng(seed)
    assert ours.num_envs == theirs.num_envs
    obs, zoo_obs = ours.reset(), theirs.reset()
    np.testing.assert_allclose(obs, zoo_obs, rtol=1e-6, atol=1e-6)
    ended = 0
    for _ in range(steps):
        actions = rng.uniform(-1.0, 1.0, size=(ours.num_envs, 1)).astype(np.float32)
        obs, rewards, dones, infos = ours.step(actions)
        zoo_obs, zoo_rewards, zoo_dones, zoo_infos = theirs.step(actions)
        np.testing.assert_allclose(obs, zoo_obs, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(rewards, zoo_rewards, rtol=1e-4, atol=1e-6)
        assert np.array_equal(dones, zoo_dones)
        for i in np.flatnonzero(dones):
            assert infos[i]["TimeLimit.truncated"] == zoo_infos[i]["TimeLimit.truncated"]
            np.testing.assert_allclose(
                infos[i]["terminal_observation"], zoo_infos[i]["terminal_observation"], rtol=1e-5, atol=1e-5
            )
            assert infos[i]["episode"]["l"] == zoo_infos[i]["episode"]["l"]
            ended += 1
    return ended, steps


@pytest.mark.parametrize("batched", [False, True], ids=["make_vec_env", "batched"])
@pytest.mark.parametrize("guarded", [False, True], ids=["ppo", "ppo+WheelLimitGuard"])
def test_make_env_steps_as_rl_zoo3s_training_env(guarded, batched, tmp_path):
    """make_env (rl-zoo3's construction, or the batched env through SB3VecEnv) against rl-zoo3's own env."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from omr_gym.sb3 import SB3VecEnv, SB3WheelLimitGuard

    file = _guard_recipe(tmp_path) if guarded else recipe("ppo")
    ours = sb3(file)
    zoo = _zoo_read(file, ours.algo, tmp_path)
    env = ours.make_env(seed=zoo["manager"].seed, batched=batched)
    assert isinstance(env, VecNormalize) and isinstance(zoo["env"], VecNormalize)
    if batched:
        assert isinstance(env.venv, SB3WheelLimitGuard if guarded else SB3VecEnv)
    else:
        assert isinstance(env.venv, DummyVecEnv)
        assert isinstance(env.venv.envs[0], WheelLimitGuard) is guarded
    # 700 steps: every sub-env is truncated at 300 and 600 steps (the recipe's time limit), so
    # the autoresets and the terminal observations are compared too.
    ended, _ = _lockstep(env, zoo["env"], 700)
    assert ended >= 2 * ours.n_envs


def test_a_recipe_with_wheel_limit_guard_trains_within_the_limit(tmp_path):
    """The unit action scale's -1 is u_R = 0 and +1 is u_max; the guard keeps every wheel within q_max."""
    ours = sb3(_guard_recipe(tmp_path), algo="ppo")
    assert [cls.__name__ for cls, _ in ours.env_wrappers] == ["WheelLimitGuard"]
    env = ours.make_env(seed=0, batched=True).venv  # the SB3 guard, without the reward normalisation
    env.venv.info_keys = ("saturated", "action", "max_feasible_speed")
    env.reset()
    limits = env.venv.venv.max_feasible_speed.copy()  # the limit at the state each action acts from
    for a in (1.0, -1.0, 0.3):
        for _ in range(40):
            _, _, _, infos = env.step(np.full((ours.n_envs, 1), a, np.float32))
            assert not any(i["saturated"] for i in infos)
            for i, limit in zip(infos, limits, strict=True):
                expected = 0.0 if a == -1.0 else min((a + 1) * 0.2, limit)
                assert i["action"] <= limit and i["action"] == pytest.approx(expected, rel=2e-6, abs=1e-12)
            limits = np.array([i["max_feasible_speed"] for i in infos])


def test_a_wrapper_with_keyword_arguments_is_read_as_rl_zoo3_reads_it(tmp_path):
    """rl-zoo3's list-of-{name: kwargs} form (a guard with a penalty on what it removed)."""
    file = _guard_recipe(tmp_path, env_wrapper=[{"omr_gym.guard.WheelLimitGuard": {"penalty": 0.02}}])
    ours = sb3(file, algo="ppo")
    assert ours.env_wrappers == ((WheelLimitGuard, {"penalty": 0.02}),)
    # The batched SB3 guard takes no arguments: the DummyVecEnv construction is the one that fits.
    with pytest.raises(ValueError, match=r"^batched=True: env_wrapper WheelLimitGuard has no batched equivalent"):
        ours.make_env(batched=True)
    # A plain name, as a one-element list, and the first word of the file's name as the algorithm.
    plain = _guard_recipe(tmp_path)
    assert (
        sb3(plain).env_wrappers
        == sb3(_guard_recipe(tmp_path, env_wrapper=["omr_gym.guard.WheelLimitGuard"])).env_wrappers
    )
    assert sb3(plain).algo == "ppo" and algorithm(plain) == "ppo"


def test_algorithm_is_the_recipe_names_first_word():
    assert [algorithm(name) for name in ("ppo", "sac", "ppo_guarded")] == ["ppo", "sac", "ppo"]
    assert all(algorithm(name) == sb3(name).algo for name in recipes())
    with pytest.raises(ValueError, match="no shipped recipe for 'a2c_x'"):
        algorithm("a2c_x")


def test_other_env_wrappers_wrap_each_gym_env(tmp_path):
    from stable_baselines3.common.vec_env import DummyVecEnv

    ours = sb3(_guard_recipe(tmp_path, env_wrapper=["gymnasium.wrappers.ClipAction", "omr_gym.guard.WheelLimitGuard"]))
    env = ours.make_env(seed=0).venv
    assert isinstance(env, DummyVecEnv) and env.num_envs == ours.n_envs
    assert isinstance(env.envs[0], WheelLimitGuard) and isinstance(env.envs[0].env, gym.wrappers.ClipAction)
    with pytest.raises(ValueError, match=r"^batched=True: env_wrapper ClipAction has no batched equivalent"):
        ours.make_env(batched=True)
    with pytest.raises(ValueError, match="batched must be True or False"):
        ours.make_env(batched="yes")


def test_unknown_recipes_and_bad_values_raise_one_line_value_errors(tmp_path):
    shipped = ", ".join(recipes())
    with pytest.raises(ValueError, match=f"^no shipped recipe for 'a2c'; shipped: {shipped}$"):
        sb3("a2c")
    with pytest.raises(ValueError, match="algo 'ppo2'; valid choices: a2c, ddpg, dqn, ppo, sac, td3"):
        sb3("ppo", algo="ppo2")
    with pytest.raises(ValueError, match="does not exist"):
        sb3(tmp_path / "missing.yml")
    cases = {
        "learning_rate": ("exp_3e-4", "learning_rate must be a number or 'lin_<initial value>'"),
        "policy_kwargs": ("dict(activation_fn=nn.Nope)", "policy_kwargs 'dict"),
        "env_wrapper": ("omr_gym.guard.NoSuchWrapper", "env_wrapper 'omr_gym.guard.NoSuchWrapper'"),
        "frame_stack": (4, "'frame_stack' is not supported outside rl-zoo3"),
        "n_envs": (0, "n_envs must be a positive integer"),
    }
    for key, (value, message) in cases.items():
        file = _guard_recipe(tmp_path, **{key: value})
        with pytest.raises(ValueError, match=message) as error:
            sb3(file)
        assert "\n" not in str(error.value)
    other = tmp_path / "other.yml"
    other.write_text("CartPole-v1:\n  n_timesteps: 1000\n")
    with pytest.raises(ValueError, match=f"has no {ENV_ID} entry"):
        sb3(other, algo="ppo")
    with pytest.raises(ValueError, match="the algorithm of recipe 'other'"):
        sb3(_guard_recipe(tmp_path).rename(tmp_path / "other.yml"))


def _readme_benchmark():
    spec = importlib.util.spec_from_file_location("readme_snippet", ROOT / "benchmarks" / "readme_snippet.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_the_readme_snippet_runs_as_printed_on_a_short_budget(tmp_path, monkeypatch):
    """The README's block, exec'd as the benchmark execs it, with the budget cut to one PPO rollout."""
    from stable_baselines3 import PPO

    bench = _readme_benchmark()
    code = bench.snippet()
    assert "sb3(" in code and ".learn(" in code
    budgets = []
    real = PPO.learn

    def one_rollout(self, total_timesteps, *args, **kwargs):  # the code as printed, a shorter budget
        budgets.append(total_timesteps)
        return real(self, self.n_steps * self.n_envs, *args, **kwargs)

    monkeypatch.setattr(PPO, "learn", one_rollout)
    namespace = bench.run_snippet(code, tmp_path)
    model, recipe = namespace["model"], namespace["recipe"]
    assert len(budgets) == 1 and budgets[0] > 0
    assert isinstance(model, PPO) and model.num_timesteps == recipe.model_kwargs["n_steps"] * recipe.n_envs
    assert model.get_vec_normalize_env() is not None  # the recipe's reward normalisation
    assert list(tmp_path.glob("*.zip")), "the snippet saves its model"


def test_the_readme_snippet_is_found_by_its_marker(tmp_path):
    bench = _readme_benchmark()
    readme = tmp_path / "README.md"
    readme.write_text(f"text\n{bench.MARKER}\n\n```python\nx = 1\n```\n\n```python\ny = 2\n```\n")
    assert bench.snippet(readme) == "x = 1\n"
    readme.write_text("no marker\n```python\nx = 1\n```\n")
    with pytest.raises(ValueError, match="exactly once"):
        bench.snippet(readme)
