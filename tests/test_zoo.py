"""The shipped rl-zoo3 recipes: their format, the untrained PPO policy, a short rl-zoo3 run.

docs/tuning.md documents the commands these tests run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from omr_gym import ENV_ID
from omr_gym.guard import WheelLimitGuard
from omr_gym.hyperparams import algorithm, recipe, recipes
from omr_gym.rollout import rollout

pytest.importorskip("rl_zoo3", reason="the zoo extra is not installed (pip install -e .[zoo])")
yaml = pytest.importorskip("yaml", reason="PyYAML is not installed (pip install -e .[zoo])")

ROOT = Path(__file__).resolve().parents[1]
ALGOS = ("ppo", "sac")  # the algorithms of the shipped recipes (TD3 has none: docs/baselines.md)


def _zoo(*args: str, timeout: float, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    """``python -m <args>`` from the repository root, this checkout's packages first."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    return subprocess.run(
        [sys.executable, "-m", *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, check=False
    )


@pytest.mark.parametrize("algo", recipes())
def test_recipe_is_an_rl_zoo3_file_for_the_unit_action_scale(algo):
    import importlib  # noqa: F401 - rl-zoo3 evaluates policy_kwargs with importlib and nn in scope

    from torch import nn  # noqa: F401

    path = recipe(algo)
    assert path.name == f"{algo}.yml" and path.is_file()
    assert algorithm(algo) in ALGOS
    entry = yaml.safe_load(path.read_text())[ENV_ID]
    assert entry["policy"] == "MlpPolicy"
    assert int(entry["n_timesteps"]) > 0
    kwargs = entry["env_kwargs"]
    assert kwargs["action_scale"] == "unit" and kwargs["observation"] == "extended"
    env = gym.make(ENV_ID, **kwargs)
    assert env.action_space.low[0] == -1.0 and env.action_space.high[0] == 1.0
    assert isinstance(eval(entry["policy_kwargs"]), dict)
    # Observations are never normalised: the model zip alone is the policy (harness.zoo.load_agent).
    normalize = entry.get("normalize", False)
    if isinstance(normalize, str):
        normalize = eval(normalize)
    assert normalize is False or (isinstance(normalize, dict) and normalize.get("norm_obs") is False)


def test_recipe_names_the_shipped_files_only():
    assert set(ALGOS) <= set(recipes())  # one recipe per algorithm at least
    with pytest.raises(ValueError, match=f"no shipped recipe for 'a2c'; shipped: {', '.join(recipes())}$"):
        recipe("a2c")


def test_a_recipe_trains_the_algorithm_its_name_starts_with():
    assert [algorithm(name) for name in ("ppo", "SAC", "ppo_guarded")] == ["ppo", "sac", "ppo"]
    with pytest.raises(ValueError, match="no shipped recipe for 'ppo_nonesuch'"):
        algorithm("ppo_nonesuch")


@pytest.mark.parametrize("algo", recipes())
def test_a_recipe_trains_behind_the_guard_exactly_when_rl_zoo3_wraps_its_envs_in_it(algo):
    from rl_zoo3.utils import get_wrapper_class

    from harness.zoo import recipe_hyperparams, trains_behind_guard

    hyperparams = recipe_hyperparams(algo)
    env = gym.make(ENV_ID, **hyperparams["env_kwargs"])
    wrapper = get_wrapper_class(hyperparams)  # what rl-zoo3 applies to every training env
    wrapped = wrapper(env) if wrapper is not None else env
    layers = []
    while isinstance(wrapped, gym.Wrapper):
        layers.append(type(wrapped))
        wrapped = wrapped.env
    assert trains_behind_guard(algo) == any(issubclass(layer, WheelLimitGuard) for layer in layers)


def test_the_guard_is_found_in_each_of_rl_zoo3s_wrapper_formats(monkeypatch):
    import harness.zoo as zoo

    formats = [
        ("omr_gym.guard.WheelLimitGuard", True),
        ("omr_gym.WheelLimitGuard", True),  # the package's re-export is the same class
        (["gymnasium.wrappers.ClipReward"], False),
        (["gymnasium.wrappers.ClipReward", "omr_gym.guard.WheelLimitGuard"], True),
        ([{"omr_gym.guard.WheelLimitGuard": {}}], True),  # a wrapper with its keyword arguments
        (None, False),
    ]
    for wrappers, guarded in formats:
        monkeypatch.setattr(zoo, "recipe_hyperparams", lambda algo, w=wrappers: {"env_wrapper": w})
        assert zoo.trains_behind_guard("ppo") is guarded, wrappers


@pytest.mark.slow
def test_untrained_ppo_from_the_recipe_drives_at_u_ref(tmp_path):
    """rl-zoo3's PPO before any update: its deterministic action is about u_ref, no stall."""
    from agents.constant import ConstantSpeedAgent
    from agents.policy import PolicyAgent
    from harness.zoo import recipe_hyperparams, untrained_model

    model = untrained_model("ppo", seed=0, log_folder=tmp_path)
    kwargs = recipe_hyperparams("ppo")["env_kwargs"]
    # The paper's path and episode length (the recipe trains on a path choice, 300-step episodes).
    env = gym.make(ENV_ID, **{**kwargs, "path": "eight", "max_episode_steps": 1200})
    agent = PolicyAgent(model, kwargs["observation"])
    assert agent.action_scale == "unit"
    policy = rollout(env, agent, options={"scenario": "paper"})
    constant = rollout(env, ConstantSpeedAgent(env.unwrapped.config.u_ref), options={"scenario": "paper"})
    speeds = [agent.action(env.observation_space.sample()) for _ in range(20)]
    assert np.all(np.abs(np.array(speeds) - 0.2) < 0.02), speeds  # mean action 0 -> u_R = u_max / 2
    assert abs(policy.cost / constant.cost - 1.0) < 0.10, (policy.cost, constant.cost)
    assert policy.travel > 0.9 * constant.travel


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """``rl_zoo3.train`` with the shipped PPO recipe for one rollout (8 envs x 256 steps)."""
    folder = tmp_path_factory.mktemp("zoo")
    result = _zoo(
        "rl_zoo3.train", "--algo", "ppo", "--env", ENV_ID, "--gym-packages", "omr_gym",
        "--conf-file", str(recipe("ppo")), "-n", "2048", "--seed", "1000", "-f", str(folder / "logs"),
        "--eval-freq", "-1", "--num-threads", "1", "--verbose", "0",
        timeout=110,
    )  # fmt: skip
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-3000:]
    return folder


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_rl_zoo3_train_writes_a_model_that_evaluates_with_the_paper_metrics(ppo_run):
    from agents.policy import PolicyAgent
    from harness.zoo import load_agent, run_directory

    run = run_directory(ppo_run / "logs", "ppo")
    assert (run / f"{ENV_ID}.zip").is_file()
    assert (run / ENV_ID / "config.yml").is_file() and (run / ENV_ID / "vecnormalize.pkl").is_file()
    agent = load_agent(run)
    assert agent.observation == "extended" and agent.action_scale == "unit" and not agent.guard
    # The same zip through PolicyAgent directly (a plain SB3 zip: the variant is passed).
    direct = PolicyAgent.load(run / f"{ENV_ID}.zip", observation="extended")
    env = gym.make(ENV_ID, observation="extended")  # the physical scale: rollout maps u_R
    episode = rollout(env, agent, options={"scenario": "paper"})
    assert episode.steps == 1200 and np.isfinite(episode.cost) and episode.cost > 0
    assert episode.metrics.saturated_steps >= 0 and episode.travel > 0
    again = rollout(
        gym.make(ENV_ID, observation="extended", action_scale="unit"), direct, options={"scenario": "paper"}
    )
    assert again.cost == pytest.approx(episode.cost, rel=1e-6)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_enjoy_and_record_video_run_on_the_trained_model(ppo_run):
    logs = str(ppo_run / "logs")
    enjoy = _zoo(
        "rl_zoo3.enjoy", "--algo", "ppo", "--env", ENV_ID, "--gym-packages", "omr_gym", "-f", logs,
        "-n", "30", "--no-render", "--deterministic", timeout=60,
    )  # fmt: skip
    assert enjoy.returncode == 0, enjoy.stderr[-3000:]
    videos = ppo_run / "videos"
    video = _zoo(
        "harness.zoo", "record-video", "--algo", "ppo", "--env", ENV_ID, "-f", logs, "-n", "20",
        "-o", str(videos), "--deterministic", timeout=60,
    )  # fmt: skip
    assert video.returncode == 0, video.stderr[-3000:]
    assert list(videos.glob("*.mp4")), list(videos.iterdir()) if videos.exists() else "no video folder"


@pytest.mark.slow
def test_the_module_colon_id_form_is_not_an_rl_zoo3_env_id(tmp_path):
    """``--env omr_gym:OMRPathFollow-v0`` fails: rl-zoo3 looks the id up in the registry as given."""
    result = _zoo(
        "rl_zoo3.train", "--algo", "ppo", "--env", f"omr_gym:{ENV_ID}", "--conf-file", str(recipe("ppo")),
        "-n", "64", "-f", str(tmp_path), timeout=60,
    )  # fmt: skip
    assert result.returncode != 0
    assert f"omr_gym:{ENV_ID} not found in gym registry" in result.stderr


def test_a_run_that_normalised_observations_acts_on_raw_ones_through_its_saved_statistics(tmp_path):
    from harness.zoo import ObservationNormalizedAgent, load_agent, run_directory, untrained_model

    normalize = "{'norm_obs': True, 'norm_reward': True}"
    model = untrained_model("ppo_guarded", seed=0, log_folder=tmp_path, hyperparams={"normalize": normalize})
    venv = model.get_vec_normalize_env()
    venv.reset()
    for _ in range(50):  # statistics away from the initial (mean 0, var 1)
        venv.step(np.array([[venv.action_space.sample()[0]] for _ in range(venv.num_envs)], np.float32))
    run = run_directory(tmp_path, "ppo")
    model.save(run / f"{ENV_ID}.zip")
    venv.save(run / ENV_ID / "vecnormalize.pkl")
    agent = load_agent(run, guard=True)
    assert isinstance(agent, ObservationNormalizedAgent) and agent.guard and agent.env_observation == "extended"
    assert not np.allclose(agent.mean, 0.0)
    env = gym.make(ENV_ID, observation="extended")
    obs, info = env.reset(seed=3)
    for _ in range(20):
        seen = venv.normalize_obs(obs[None, :])  # what the policy saw in training
        action, _ = model.predict(seen, deterministic=True)
        expected = min((float(np.clip(action[0, 0], -1.0, 1.0)) + 1.0) * 0.2, 0.999999 * info["max_feasible_speed"])
        u = agent.act(obs, info)
        assert u == pytest.approx(expected, rel=1e-4, abs=1e-6)
        obs, _, _, _, info = env.step(np.array([u], np.float32))
    model.save(run / "rl_model_100_steps.zip")
    with pytest.raises(ValueError, match="final model"):
        load_agent(run / "rl_model_100_steps.zip")


@pytest.mark.parametrize("centre", [None, "half", "reference"])
def test_a_run_behind_the_feasible_speed_action_acts_on_the_feasible_speed(tmp_path, centre):
    from harness.zoo import feasible_speed_reading, load_agent, recipe_hyperparams, run_directory, untrained_model
    from omr_gym.guard import FeasibleSpeedAgent, GuardedAgent, feasible_speed

    name = "omr_gym.guard.FeasibleSpeedAction"
    wrappers = [name if centre is None else {name: {"centre": centre}}]
    kwargs = {**recipe_hyperparams("ppo_guarded")["env_kwargs"], "u_ref": 0.15}  # the run's own u_ref is read
    hyperparams = {"env_wrapper": wrappers, "env_kwargs": kwargs}
    model = untrained_model("ppo_guarded", seed=0, log_folder=tmp_path, hyperparams=hyperparams)
    run = run_directory(tmp_path, "ppo")
    model.save(run / f"{ENV_ID}.zip")
    assert feasible_speed_reading(run) == {"centre": centre or "half", "u_ref": 0.15}
    agent = load_agent(run)
    assert isinstance(agent, FeasibleSpeedAgent) and not agent.agent.guard
    assert isinstance(load_agent(run, guard=True), GuardedAgent)
    env = gym.make(ENV_ID, observation="extended", u_ref=0.15)
    obs, info = env.reset(seed=3)
    u_ref = 0.15 if centre == "reference" else None
    for _ in range(20):
        action, _ = model.predict(obs, deterministic=True)
        expected = feasible_speed(float(action[0]), info["max_feasible_speed"], 0.4, u_ref)
        u = agent.act(obs, info)
        assert u == pytest.approx(expected, rel=1e-4, abs=1e-6)
        obs, _, _, _, info = env.step(np.array([u], np.float32))


@pytest.mark.parametrize("centre", ["half", "reference"])
def test_evaluate_scores_a_zip_of_a_feasible_speed_run_as_that_run_acts(tmp_path, centre):
    import json

    from cli_signals import run_evaluate

    from agents.policy import PolicyAgent
    from harness.zoo import load_agent, run_directory, untrained_model
    from omr_gym.guard import FeasibleSpeedAgent

    wrappers = [{"omr_gym.guard.FeasibleSpeedAction": {"centre": centre}}]
    model = untrained_model("ppo_guarded", seed=0, log_folder=tmp_path, hyperparams={"env_wrapper": wrappers})
    run = run_directory(tmp_path, "ppo")
    model.save(run / f"{ENV_ID}.zip")
    out = tmp_path / "out"
    zip_path = run / f"{ENV_ID}.zip"
    proc = run_evaluate("--policy", f"mine={zip_path}", "--agents", "MPC15", "--seeds", "3-3", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    mine = json.loads((out / "results.json").read_text())["agents"]["mine"]
    # The untrained policy's action ~0 is half the feasible speed, or u_ref (the limit where
    # lower) with the centre "reference"; u_ref = 0.2 m/s on the env's unit scale.
    assert mine["saturated_steps"] == 0
    env = gym.make(ENV_ID, observation="extended", path="eight")
    expected = rollout(env, load_agent(run), seed=3).cost
    assert mine["episodes"][0]["episode_cost"] == pytest.approx(expected, rel=1e-9)
    # Another reading (the env's unit scale; the other centre) gives another episode.
    policy = PolicyAgent.load(run / f"{ENV_ID}.zip")
    other = policy if centre == "half" else FeasibleSpeedAgent(policy, centre="half")
    assert abs(rollout(env, other, seed=3).cost - expected) > 0.1 * expected
