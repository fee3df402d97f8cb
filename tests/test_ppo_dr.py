"""PPO with domain randomisation: the commands-sent observation, its policies and its training env."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import omr_gym  # noqa: F401  (registers the env)
from agents.model_files import read_metadata, write_metadata
from agents.policy import PolicyAgent, save_policy
from harness.catalogue import agent_spec, make_env
from harness.pipeline import PPO_SEED, make_vec_env
from harness.train_options import OptionsError, TrainOptions
from omr_gym import ENV_ID
from omr_gym.history import CommandHistory

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "ppo_dr_omr.zip"


def _history_env(length: int = 2, **kwargs) -> CommandHistory:
    return CommandHistory(gym.make(ENV_ID, observation="extended", **kwargs), length)


def _drive(env: gym.Env, seed: int, actions: np.ndarray) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for u in actions:
        obs, *_ = env.step(np.array([u]))
        out.append(obs)
    return np.array(out)


def test_the_history_is_the_env_s_commands_in_flight_at_the_same_delay():
    actions = np.random.default_rng(1).uniform(-0.1, 0.5, 40)  # some outside the box: the env clips them
    own = _drive(gym.make(ENV_ID, perturbation="harsh", observation="extended+history"), 3, actions)
    ours = _drive(_history_env(2, perturbation="harsh"), 3, actions)
    np.testing.assert_array_equal(own, ours)
    assert ours.shape == (41, 12)
    assert ours[0, 10:].tolist() == [0.0, 0.0]  # at rest at reset
    assert ours[-1, 11] == pytest.approx(np.clip(actions[-1], 0.0, 0.4), abs=1e-7)


def test_a_shorter_delay_sees_the_last_commands_sent_which_have_acted():
    actions = np.array([0.1, 0.2, 0.3])
    obs = _drive(_history_env(2), 0, actions)  # nominal: no delay
    np.testing.assert_allclose(obs[:, 10:], [[0, 0], [0, 0.1], [0.1, 0.2], [0.2, 0.3]], atol=1e-7)
    plain = _drive(gym.make(ENV_ID, observation="extended"), 0, actions)
    np.testing.assert_array_equal(obs[:, :10], plain)


def test_the_history_refuses_a_delay_it_cannot_see_and_another_observation():
    with pytest.warns(UserWarning, match="shorter than the env's delay of 2 steps: the policy sees only the last 1"):
        env = _history_env(1, perturbation="harsh")  # allowed: a sweep past the training delays
    assert env.observation_space.shape == (11,)
    with pytest.raises(ValueError, match="build it with observation='extended'"):
        CommandHistory(gym.make(ENV_ID, observation="errors"), 1)


@pytest.mark.parametrize(
    ("preset", "scale", "expected"),
    [("nominal", 1.0, [0.0, 0.0, 0.0]), ("realistic", 1.0, [1.0, 1.0, 0.12]), ("harsh", 0.5, [1.0, 1.0, 0.105])],
)
def test_the_design_constants_follow_the_commands_and_are_the_plant_s_design_not_its_draw(preset, scale, expected):
    actions = np.random.default_rng(2).uniform(0.0, 0.4, 12)
    env = CommandHistory(
        gym.make(ENV_ID, observation="extended", perturbation=preset, perturbation_scale=scale), 2, design=True
    )
    assert env.observation_space.shape == (15,)
    plain = _drive(_history_env(2, perturbation=preset, perturbation_scale=scale), 5, actions)
    for seed in (5, 6):  # another episode draws another battery and traction: the constants stay
        obs = _drive(env, seed, actions)
        assert all(env.observation_space.contains(o) for o in obs)
        np.testing.assert_allclose(obs[:, 12:], np.tile(expected, (len(obs), 1)), rtol=1e-6)
    np.testing.assert_array_equal(_drive(env, 5, actions)[:, :12], plain)
    with pytest.raises(ValueError, match="design must be True or False"):
        CommandHistory(gym.make(ENV_ID, observation="extended"), 1, design=1)


@pytest.mark.parametrize("errors", [0, 2])
def test_the_batched_history_with_design_constants_equals_single_envs_per_scale(errors):
    options = TrainOptions(
        perturbation="realistic",
        perturbation_scales=(0, 1),
        observation="extended+history",
        design_context=True,
        error_history=errors,
        num_envs=4,
        paths="eight",
    )
    env = make_vec_env(options)
    obs = env.reset()
    assert obs.shape == (4, 14 + 3 * errors)  # 10 extended, 1 command, the past errors, 3 design constants
    actions = np.random.default_rng(3).uniform(0.0, 0.4, 6).astype(np.float32)
    for u in actions:
        obs, _, _, _ = env.step(np.full((4, 1), u, np.float32))
    for position, scale in enumerate((0, 0, 1, 1)):  # grouped by scale, seeded by position
        single = CommandHistory(
            gym.make(ENV_ID, observation="extended", path="eight", perturbation="realistic", perturbation_scale=scale),
            1,
            design=True,
            error_history=errors,
        )
        expected = _drive(single, PPO_SEED + 1000 * options.seed + position, actions)[-1]
        np.testing.assert_allclose(obs[position], expected, atol=1e-6)
    np.testing.assert_allclose(obs[:2, -3:], 0.0)  # the nominal robot: all design constants 0
    np.testing.assert_allclose(obs[2:, -3:], [[1.0, 1.0, 0.12]] * 2, rtol=1e-6)
    with pytest.raises(OptionsError, match="design_context: the design constants follow the command history"):
        TrainOptions(design_context=True)


@pytest.fixture(scope="module")
def design_zip(tmp_path_factory):
    """A tiny PPO on the 1-command history with the design constants."""
    from stable_baselines3 import PPO

    env = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 1, design=True)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    path = tmp_path_factory.mktemp("design") / "design.zip"
    return save_policy(model, path, "extended+history", guard=False, design_context=True)


def test_a_design_context_policy_round_trips_and_refuses_an_env_without_the_constants(design_zip, tmp_path):
    meta = read_metadata(design_zip)
    assert meta["history_length"] == 1 and meta["design_context"] is True
    agent = PolicyAgent.load(design_zip)
    assert (agent.history_length, agent.design_context) == (1, True)
    env = agent.make_env(perturbation="realistic")
    assert isinstance(env, CommandHistory) and env.design
    agent.check_env(env)
    obs, info = env.reset(seed=0)
    expected = float(np.clip(agent.model.predict(obs, deterministic=True)[0][0], 0.0, 0.4))
    assert agent.act(obs, info) == pytest.approx(expected, abs=1e-5)
    with pytest.raises(ValueError, match="gives 11"):
        agent.check_env(_history_env(1, perturbation="realistic"))
    with pytest.raises(ValueError, match="CommandHistory has design=False; the policy takes design=True"):
        agent.check_env(_history_env(4, perturbation="realistic"))  # 10 + 4 values, but commands only
    (tmp_path / "ppo_dr_omr.zip").write_bytes(design_zip.read_bytes())
    built = make_env(agent_spec("PPO-DR", None, tmp_path), "eight", 20, observation="extended+history")
    assert isinstance(built, CommandHistory) and built.design and built.length == 1
    for bad, match in (
        ({"design_context": "yes"}, "design_context must be True or False"),
        ({"design_context": False}, r"history_length=1 but the policy's observation space has 14 values"),
    ):
        copy = tmp_path / "bad.zip"
        copy.write_bytes(design_zip.read_bytes())
        write_metadata(copy, {**meta, **bad})
        with pytest.raises(ValueError, match=match):
            PolicyAgent.load(copy)


def test_design_constants_need_a_perturbation_and_a_history_wraps_the_extended_env_once():
    with pytest.raises(OptionsError, match="on the nominal robot the design constants are 0"):
        TrainOptions(observation="extended+history", design_context=True)
    inner = CommandHistory(gym.make(ENV_ID, observation="extended"), 1, design=True)
    with pytest.raises(ValueError, match=r"the wrapped env gives 14 \(a CommandHistory inside another\?\)"):
        CommandHistory(inner, 1)
    again = gym.make(inner.spec)  # the wrapper records its arguments: the spec rebuilds it
    assert isinstance(again, CommandHistory) and (again.length, again.design) == (1, True)


def test_vector_envs_of_the_policy_s_own_env_pass_check_env_and_rescaled_actions_do_not(design_zip):
    from stable_baselines3.common.vec_env import DummyVecEnv

    agent = PolicyAgent.load(design_zip)
    sync = gym.make_vec(ENV_ID, 2, "sync", observation="extended", perturbation="realistic", wrappers=[agent.wrap_env])
    agent.check_env(sync)
    agent.check_env(DummyVecEnv([lambda: agent.make_env(perturbation="realistic")] * 2))
    with pytest.raises(ValueError, match="CommandHistory has design=False"):
        agent.check_env(DummyVecEnv([lambda: _history_env(4, perturbation="realistic")] * 2))
    with pytest.raises(ValueError, match="rescaled the env's action space"):
        unit = np.float32(-1.0), np.float32(1.0)  # float32 bounds, as the action space's dtype
        agent.check_env(gym.wrappers.RescaleAction(agent.make_env(perturbation="realistic"), *unit))


def test_a_plain_zip_whose_size_fits_both_readings_must_say_which(design_zip, tmp_path):
    from agents.loading import history_spec

    plain = tmp_path / "plain.zip"
    with zipfile.ZipFile(design_zip) as src, zipfile.ZipFile(plain, "w") as dst:
        for item in src.infolist():
            if item.filename != "omr_gym.json":
                dst.writestr(item, src.read(item.filename))
    with pytest.raises(ValueError, match=r"with 4 commands, or with 1 commands and the 3 design constants"):
        PolicyAgent.load(plain, observation="extended+history")
    agent = PolicyAgent.load(plain, observation="extended+history", design_context=True)
    assert (agent.history_length, agent.design_context) == (1, True)
    assert PolicyAgent.load(plain, observation="extended+history", design_context=False).history_length == 4
    assert history_spec(design_zip) == (1, True, 0)
    no_length = tmp_path / "ppo_dr_omr.zip"  # evaluate.py reads the zip as PolicyAgent.load does
    no_length.write_bytes(design_zip.read_bytes())
    write_metadata(no_length, {k: v for k, v in read_metadata(design_zip).items() if k != "history_length"})
    env = make_env(agent_spec("PPO-DR", None, tmp_path), "eight", 20, observation="extended+history")
    assert isinstance(env, CommandHistory) and (env.length, env.design) == (1, True)
    no_design = tmp_path / "no_design.zip"
    no_design.write_bytes(design_zip.read_bytes())
    write_metadata(no_design, {k: v for k, v in read_metadata(design_zip).items() if k != "design_context"})
    with pytest.raises(ValueError, match=r"without design constants; with them \(design_context\) it would be 1"):
        PolicyAgent.load(no_design)


@pytest.fixture(scope="module")
def history_zip(tmp_path_factory):
    """A tiny PPO on the 2-command history, saved with its perturbation."""
    from stable_baselines3 import PPO

    env = _history_env(2, perturbation="realistic")
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    path = tmp_path_factory.mktemp("dr") / "dr.zip"
    record = {"preset": "realistic", "scales": [0.0, 1.0, 1.5], "delays": [0, 1, 2]}
    return save_policy(model, path, "extended+history", guard=False, perturbation=record)


def test_an_extended_history_policy_round_trips_through_save_and_load(history_zip):
    meta = read_metadata(history_zip)
    assert meta["observation"] == "extended+history" and meta["history_length"] == 2
    agent = PolicyAgent.load(history_zip)
    assert (agent.observation, agent.history_length, agent.env_observation) == ("extended+history", 2, "extended")
    assert agent.perturbation == {"preset": "realistic", "scales": [0.0, 1.0, 1.5], "delays": [0, 1, 2]}
    env = agent.make_env(perturbation="realistic")
    agent.check_env(env)
    obs, info = env.reset(seed=0)
    for _ in range(5):
        obs, *_ = env.step(np.array([agent.act(obs, info)]))
    expected = float(np.clip(agent.model.predict(obs, deterministic=True)[0][0], 0.0, 0.4))
    assert agent.act(obs, info) == pytest.approx(expected, abs=1e-5)


def test_load_refuses_a_history_length_that_contradicts_the_network(history_zip, tmp_path):
    copy = tmp_path / "bad.zip"
    copy.write_bytes(history_zip.read_bytes())
    write_metadata(copy, {**read_metadata(history_zip), "history_length": 1})
    with pytest.raises(ValueError, match=r"history_length=1 but the policy's observation space has 12 values"):
        PolicyAgent.load(copy)
    with pytest.raises(ValueError, match=r"observation='extended' \(10 values\) but the policy's observation space"):
        PolicyAgent.load(history_zip, observation="extended")


def test_the_policy_refuses_an_env_that_does_not_show_its_history(history_zip):
    agent = PolicyAgent.load(history_zip)
    with pytest.raises(
        ValueError, match=r"expects the 'extended\+history' observation \(12 values\) but the env gives 10"
    ):
        agent.check_env(gym.make(ENV_ID, observation="extended", perturbation="realistic"))
    with pytest.raises(ValueError, match=r"gives 11: build the env with agent\.make_env"):
        agent.check_env(gym.make(ENV_ID, observation="extended+history", perturbation="realistic"))
    with pytest.raises(ValueError, match="gives 13"):
        agent.check_env(_history_env(3))
    with pytest.warns(UserWarning, match="shorter than the env's delay of 4 steps"):
        agent.make_env(perturbation="harsh", perturbation_scale=2.0)
    agent.check_env(gym.make(ENV_ID, observation="extended+history", perturbation="harsh"))  # its own 2 in flight
    agent.check_env(agent.make_env())  # nominal, no delay: the last 2 commands sent


def test_the_catalogue_names_the_memory_model_and_builds_its_env_with_the_past_errors():
    spec = agent_spec("PPO-DR-MEM", None, ROOT / "models")
    env = make_env(spec, "eight", 50, observation="extended+history", perturbation="realistic")
    assert isinstance(env, CommandHistory) and (env.length, env.design, env.error_history) == (1, True, 4)
    PolicyAgent.load(spec.model).check_env(env)


def test_the_catalogue_builds_the_policy_s_env_under_a_perturbation(history_zip, tmp_path):
    (tmp_path / "ppo_dr_omr.zip").write_bytes(history_zip.read_bytes())
    spec = agent_spec("PPO-DR", None, tmp_path)
    env = make_env(spec, "eight", 50, observation="extended+history", perturbation="realistic")
    assert isinstance(env, CommandHistory) and env.length == 2
    assert env.unwrapped.config.plant.delay_steps == 1
    PolicyAgent.load(spec.model).check_env(env)


def test_options_of_domain_randomisation():
    options = TrainOptions(
        perturbation="realistic", perturbation_scales="0,0.5,1,1.5", observation="extended+history", num_envs=8
    )
    assert options.perturbation_scales == (0.0, 0.5, 1.0, 1.5)
    assert options.delays() == (0, 1, 1, 2) and options.history_length() == 2
    assert TrainOptions(perturbation="realistic", perturbation_scales=(0, 0.4)).history_length() == 1
    assert TrainOptions.from_json(options.to_json()) == options
    with pytest.raises(OptionsError, match="perturbation_scales must be scales >= 0"):
        TrainOptions(perturbation_scales="0,-1")
    with pytest.raises(OptionsError, match=r"perturbation_scales: perturbation_scale 10: Perturbation.slip"):
        TrainOptions(perturbation="realistic", perturbation_scales=(1, 10))
    with pytest.raises(OptionsError, match="ppo_guard"):
        TrainOptions(observation="extended+history", ppo_guard=True)


def test_the_randomised_training_env_spreads_the_scales_and_never_uses_evaluation_seeds():
    options = TrainOptions(
        perturbation="realistic", perturbation_scales=(0, 1), observation="extended+history", num_envs=4, paths="eight"
    )
    env = make_vec_env(options)
    env.seed(0)  # what SB3 does with the model's seed
    assert min(env.venv._seeds) >= PPO_SEED
    obs = env.reset()
    assert obs.shape == (4, 11)
    scales = [part.venv.config.perturbation_scale for part in env.venv.envs]
    assert scales == [0.0, 1.0]
    for _ in range(3):
        obs, _, _, _ = env.step(np.full((4, 1), 0.15, np.float32))
    np.testing.assert_allclose(obs[:, 10], 0.15, rtol=1e-6)
    # sub-envs grouped by scale: position 3 is scale 1's second (seed PPO_SEED + 3), the single env with that seed
    single = _history_env(1, perturbation="realistic")
    expected = _drive(single, PPO_SEED + 3, np.full(3, np.float32(0.15)))[-1]
    np.testing.assert_allclose(obs[3], expected, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize(("design", "errors"), [(False, 0), (True, 2)])
def test_train_py_with_a_perturbation_and_a_tiny_budget(tmp_path, design, errors):
    args = ["--design-context"] if design else []
    args += ["--error-history", str(errors), "--validation-episodes", "3"]
    args += [
        "--observation", "extended+history", "--perturbation", "realistic", "--perturbation-scales", "0,1,1.5",
        "--expert", "feasible", "--bc-episodes", "3", "--bc-steps", "30", "--bc-epochs", "1", "--dagger-rounds", "1",
        "--dagger-episodes", "2", "--workers", "1", "--total-timesteps", "256", "--num-envs", "4", "--n-steps", "64",
        "--batch-size", "64", "--eval-freq", "256", "--checkpoint-freq", "256", "--no-progress",
        "--output-dir", str(tmp_path),
    ]  # fmt: skip
    result = subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    (run,) = tmp_path.iterdir()
    assert json.loads((run / "args.json").read_text())["perturbation_scales"] == [0.0, 1.0, 1.5]
    for name in ("bc_omr.zip", "ppo_omr.zip"):
        agent = PolicyAgent.load(run / name)
        assert (agent.observation, agent.history_length, agent.design_context) == ("extended+history", 2, design)
        assert agent.error_history == errors
        assert agent.perturbation == {"preset": "realistic", "scales": [0.0, 1.0, 1.5], "delays": [0, 1, 2]}
    assert PolicyAgent.load(run / "ppo_omr.zip").metadata["timesteps"] == 256
    # the run selected its weights on validation starts spread over the three scales
    validation = json.loads((run / "validation.json").read_text())
    assert [e["timesteps"] for e in validation["scores"]] == [4, 256]  # the starting policy (first step), the end
    for entry in validation["scores"]:
        assert len(entry["cost_by_scale"]) == 3 and entry["cost"] == pytest.approx(np.mean(entry["cost_by_scale"]))
    assert validation["selected"]["cost"] == min(e["cost"] for e in validation["scores"])


@pytest.mark.parametrize(("zip_name", "errors"), [("ppo_dr_omr.zip", 0), ("ppo_dr_mem_omr.zip", 4)])
def test_the_shipped_model_loads_and_acts_in_a_perturbed_env(zip_name, errors):
    agent = PolicyAgent.load(ROOT / "models" / zip_name)
    assert agent.observation == "extended+history" and agent.perturbation["preset"] == "realistic"
    assert (agent.history_length, agent.design_context, agent.error_history) == (1, True, errors)
    env = agent.make_env(perturbation="realistic", max_episode_steps=200)
    agent.check_env(env)
    obs, info = env.reset(seed=0)
    s0 = info["s"]
    for _ in range(200):
        u = agent.act(obs, info)
        assert 0.0 <= u <= 0.4
        obs, _, terminated, _, info = env.step(np.array([u]))
        assert not terminated
    assert info["s"] - s0 > 1.0  # 10 s along the path at about u_ref (0.2 m/s)


class _Probe:
    """An expert that records what it was asked at."""

    def __init__(self):
        self.asked = []

    def reset(self):
        self.asked = []

    def act(self, observation, info):
        self.asked.append((np.array(info["pose"]), info["s"], "path" in info))
        return 0.2


def test_the_delay_compensated_expert_asks_at_the_true_state_after_the_commands_in_flight():
    from agents.oracle import DelayCompensated

    env = gym.make(ENV_ID, perturbation="harsh", observation="extended")  # 2 steps of delay
    twin = gym.make(ENV_ID, perturbation="harsh", observation="extended")
    probe = _Probe()
    expert = DelayCompensated(probe, env)
    obs, info = env.reset(seed=5)
    twin.reset(seed=5)
    for u in (0.1, 0.3, 0.25):
        before = np.array(env.unwrapped.state)
        assert expert.act(obs, info) == 0.2
        np.testing.assert_array_equal(env.unwrapped.state, before)  # the env itself did not move
        obs, _, _, _, info = env.step(np.array([u]))
    # asked at step k: the true pose after the two commands in flight, i.e. the twin's at step k + 2
    truth = []
    for u in (0.1, 0.3, 0.25, 0.0, 0.0):
        truth.append(np.array(twin.step(np.array([u]))[4]["truth"]["pose"]))
    for k, (pose, _, at_reset) in enumerate(probe.asked):
        np.testing.assert_allclose(pose, truth[k + 1], atol=1e-12)
        assert at_reset == (k == 0)


def test_dart_noise_drives_off_the_labels_but_keeps_them_the_expert_s():
    from agents.bc import Task, collect

    task = [Task("eight", 100_000, 40, (("perturbation", "realistic"),))]
    clean = collect(task, "feasible", workers=1, history=1)
    noisy = collect(task, "feasible", workers=1, history=1, action_noise=0.02)
    sent = noisy.observations[1:, 10]  # the command sent at the step before each sample
    assert np.abs(sent - noisy.actions[:-1]).max() > 0.005  # the driver is not the label
    np.testing.assert_allclose(clean.observations[1:, 10], clean.actions[:-1], atol=1e-6)  # without noise it is
    # the labels are the expert's at the states visited: the largest feasible u_R (capped)
    np.testing.assert_allclose(noisy.actions, np.minimum(noisy.limits, noisy.actions.max()), rtol=1e-5)


def test_the_oracle_teacher_tracks_the_commands_really_sent_when_another_agent_drives():
    from agents.bc import LabellingAgent, NoisyExpert, make_expert

    env = gym.make(ENV_ID, path="circle", perturbation="harsh", max_episode_steps=60)  # 2 steps of delay, a lag
    oracle = make_expert("oracle", env)
    labeller = LabellingAgent(oracle)
    labeller.driver = NoisyExpert(labeller, 0.05, seed=3, u_max=0.4)
    obs, info = env.reset(seed=2)
    labeller.reset()
    for _ in range(30):
        u = labeller.act(obs, info)
        assert u != labeller.labels[-1]  # the noisy driver, not the label, is sent
        obs, _, terminated, _, info = env.step(np.array([u]))
        assert not terminated
        # the oracle's queue is the env's own commands in flight, not its own labels
        np.testing.assert_allclose(oracle.in_flight, env.unwrapped._plant.in_flight[0], rtol=1e-6)
    # and its motor estimate follows the motors the commands really sent drive
    np.testing.assert_allclose(oracle.motor_estimate, info["truth"]["wheel_speeds_motor"], atol=5e-3)


def test_the_oracle_teacher_is_refused_with_the_lookahead_and_named_in_the_options():
    with pytest.raises(OptionsError, match="expert_lookahead: the oracle MPC predicts through the delay"):
        TrainOptions(expert="oracle", expert_lookahead=True)
    assert TrainOptions(expert="oracle").expert.value == "oracle"
    assert "oracle" in TrainOptions.help_of("expert")


def test_validation_under_domain_randomisation_is_the_guarded_policy_s_cost_per_scale():
    import torch
    from stable_baselines3 import PPO

    from agents.mlp import forward, numpy_mlp
    from harness.validation_set import VALIDATION_SEED, validation_cost
    from omr_gym.rollout import rollout

    scales = (0.0, 1.0)
    options = TrainOptions(
        paths="circle",
        perturbation="realistic",
        perturbation_scales=scales,
        observation="extended+history",
        design_context=True,
        progress=False,
    )
    env = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 1, design=True)
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    with torch.no_grad():
        model.policy.action_net.bias.fill_(0.35)  # drives near the limit: the guard has work to do
    layers = numpy_mlp(model.policy)
    score = validation_cost(model.policy, options, episodes=4, far_share=0.0, steps=80)
    assert score["episodes"] == 4 and len(score["cost_by_scale"]) == 2

    class Guarded:  # the network's u_R, clipped, behind min(u_R, info["max_feasible_speed"])
        def reset(self):
            pass

        def act(self, obs, info):
            u = float(np.clip(forward(layers, np.asarray(obs, dtype=np.float64))[0], 0.0, 0.4))
            return min(u, float(info["max_feasible_speed"]))

    costs = []
    for k in range(4):  # start k at scale scales[k % 2], from seed VALIDATION_SEED + k, as one env
        base = gym.make(
            ENV_ID,
            path="circle",
            observation="extended",
            saturation="clip",
            max_episode_steps=80,
            perturbation="realistic",
            perturbation_scale=scales[k % 2],
        )
        costs.append(rollout(CommandHistory(base, 1, design=True), Guarded(), seed=VALIDATION_SEED + k).cost)
    assert score["cost_by_scale"] == pytest.approx([np.mean(costs[0::2]), np.mean(costs[1::2])], rel=1e-5)
    assert score["cost"] == pytest.approx(np.mean(costs), rel=1e-5)


# ------------------------------------------------------------------ the memory: past errors


def test_the_error_history_holds_the_errors_of_the_last_k_instants_and_the_start_s_at_reset():
    actions = np.random.default_rng(4).uniform(0.0, 0.4, 12)
    plain = _drive(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 7, actions)
    env = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 1, error_history=3)
    ours = _drive(env, 7, actions)
    assert env.observation_space.shape == (20,) and ours.shape == (13, 20)
    np.testing.assert_array_equal(ours[:, :10], plain)  # the env's own observation first, then one command
    past = ours[:, 11:].reshape(13, 3, 3)  # three past instants, oldest first, (x_e, y_e, theta_e) each
    for t in range(13):
        for j in range(3):  # instant t - 3 + j, before the start: the start's errors (the robot at rest)
            np.testing.assert_array_equal(past[t, j], plain[max(t - 3 + j, 0), :3])
    assert env.observation_space.contains(ours[-1])
    with pytest.raises(ValueError, match="error_history must be at most 20"):
        CommandHistory(gym.make(ENV_ID, observation="extended"), 1, error_history=21)
    with pytest.raises(ValueError, match="error_history must be an integer"):
        CommandHistory(gym.make(ENV_ID, observation="extended"), 1, error_history=True)


def test_after_an_autoreset_the_terminal_observation_keeps_the_episode_s_errors_and_the_new_one_starts_afresh():
    from harness.dr_env import VecCommandHistory
    from omr_gym.sb3 import SB3VecEnv
    from omr_gym.vector_env import OMRPathFollowVectorEnv

    venv = SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2, observation="extended", max_episode_steps=3))
    env = VecCommandHistory(venv, 1, 0.4, error_history=2)
    seen = [env.reset()]
    for _ in range(3):
        obs, _, dones, infos = env.step(np.full((2, 1), 0.3, np.float32))
        seen.append(obs)
    assert dones.all()  # the time limit: both finished at the third step and were reset
    for i in range(2):
        terminal = infos[i]["terminal_observation"]
        assert terminal[10] == pytest.approx(0.3)  # the last command sent
        np.testing.assert_array_equal(terminal[11:17], np.concatenate([seen[1][i, :3], seen[2][i, :3]]))
        fresh = seen[-1][i]
        assert fresh[10] == 0.0  # nothing sent yet in the new episode
        np.testing.assert_array_equal(fresh[11:17], np.tile(fresh[:3], 2))  # the new start's errors


def test_a_policy_with_an_error_history_round_trips_and_refuses_an_env_without_it(tmp_path):
    from stable_baselines3 import PPO

    env = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 1, True, 4)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    path = save_policy(
        model, tmp_path / "memory.zip", "extended+history", guard=True, design_context=True, error_history=4
    )
    meta = read_metadata(path)
    assert (meta["history_length"], meta["error_history"], meta["design_context"]) == (1, 4, True)
    agent = PolicyAgent.load(path)
    assert (agent.history_length, agent.error_history, agent.design_context) == (1, 4, True)
    own = agent.make_env(path="circle", perturbation="realistic", max_episode_steps=30)
    agent.check_env(own)
    assert own.observation_space.shape == (10 + 1 + 12 + 3,)
    obs, info = own.reset(seed=1)
    for _ in range(10):
        obs, _, _, _, info = own.step(np.array([agent.act(obs, info)]))
    raw = float(np.clip(model.predict(obs, deterministic=True)[0][0], 0.0, 0.4))
    assert agent.act(obs, info) == pytest.approx(min(raw, info["max_feasible_speed"]), abs=1e-5)
    fewer = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 4, True, 3)
    with pytest.raises(ValueError, match="holds the errors of 3 past instants; the policy takes 4"):
        agent.check_env(fewer)  # the same number of values (26), another memory
    from agents.loading import history_spec

    assert history_spec(path) == (1, True, 4)


def test_evaluate_py_scores_a_memory_policy_zip_as_the_policy_itself_drives_its_own_env(tmp_path):
    from cli_signals import run_evaluate
    from stable_baselines3 import PPO

    from omr_gym.rollout import rollout

    env = CommandHistory(gym.make(ENV_ID, observation="extended", perturbation="realistic"), 1, True, 3)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    import torch

    with torch.no_grad():
        model.policy.action_net.bias.fill_(0.3)  # a policy that drives
    zip_path = save_policy(
        model, tmp_path / "memory.zip", "extended+history", True, design_context=True, error_history=3
    )
    out = tmp_path / "out"
    proc = run_evaluate(
        "--policy", f"mem={zip_path}", "--agents", "VC", "--perturbation", "realistic", "--seeds", "2-3",
        "--episode-seconds", "2", "--no-plots", "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    scored = json.loads((out / "results.json").read_text())["agents"]["mem"]["episodes"]
    agent = PolicyAgent.load(zip_path)
    for episode in scored:
        own = agent.make_env(path="eight", perturbation="realistic", max_episode_steps=40)
        assert episode["episode_cost"] == pytest.approx(rollout(own, agent, seed=episode["seed"]).cost, rel=1e-9)
