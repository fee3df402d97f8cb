"""train.py end to end on a tiny budget, the policy loader, behaviour cloning and the shipped model."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from cli_signals import HAS_PROC, CliRun, check_stopped, reason

import omr_gym  # noqa: F401  (registers the env)
from agents.model_files import read_metadata
from agents.policy import PolicyAgent
from omr_gym import ENV_ID

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "ppo_omr.zip"
needs_signals = pytest.mark.skipif(not (HAS_PROC and os.name == "posix"), reason="needs /proc and POSIX signals")
HAS_GCC = shutil.which("gcc") is not None


@pytest.mark.slow
def test_train_smoke_run_writes_a_loadable_model(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        "--expert",
        "feasible",
        "--bc-episodes",
        "4",
        "--bc-steps",
        "60",
        "--bc-epochs",
        "2",
        "--dagger-rounds",
        "1",
        "--dagger-episodes",
        "2",
        "--total-timesteps",
        "512",
        "--num-envs",
        "2",
        "--n-steps",
        "128",
        "--batch-size",
        "64",
        "--workers",
        "1",
        "--eval-freq",
        "256",
        "--checkpoint-freq",
        "256",
        "--paths",
        "mix",
        "--output-dir",
        str(tmp_path),
        "--no-progress",
    ]
    done = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "elapsed wall time" in done.stdout
    (run_dir,) = tmp_path.iterdir()
    assert run_dir.name.startswith("OMRPathFollow-v0__ppo__s0__")
    args = json.loads((run_dir / "args.json").read_text())
    assert args["total_timesteps"] == 512 and args["expert"] == "feasible"
    assert list((run_dir / "checkpoints").glob("ppo_*_steps.zip"))
    assert list((run_dir / "tb").rglob("events.out.tfevents.*"))
    evaluations = json.loads((run_dir / "evaluations.json").read_text())
    assert evaluations and evaluations[-1]["steps"] == 1200

    agent = PolicyAgent.load(run_dir / "ppo_omr.zip")
    assert agent.observation == "extended" and agent.guard
    env = gym.make("OMRPathFollow-v0", observation=agent.observation)
    obs, info = env.reset(seed=0)
    agent.reset()
    for _ in range(5):
        u = agent.act(obs, info)
        assert isinstance(u, float) and 0.0 <= u <= min(0.4, info["max_feasible_speed"])
        obs, _, _, _, info = env.step(u)

    # --resume continues the run from a checkpoint up to a larger budget.
    checkpoint = sorted((run_dir / "checkpoints").glob("ppo_*_steps.zip"))[0]
    resumed = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "--resume",
            str(checkpoint),
            "--total-timesteps",
            "768",
            "--no-progress",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert read_metadata(run_dir / "ppo_omr.zip")["timesteps"] >= 768


def test_policy_agent_matches_sb3_predict(tmp_path):
    from stable_baselines3 import PPO

    from agents.policy import save_policy

    env = gym.make("OMRPathFollow-v0", observation="extended")
    model = PPO("MlpPolicy", env, seed=0, device="cpu")
    path = save_policy(model, tmp_path / "m.zip", "extended", guard=False)
    agent = PolicyAgent.load(path)
    assert agent.observation == "extended" and not agent.guard
    obs, info = env.reset(seed=1)
    for _ in range(20):
        expected, _ = model.predict(obs, deterministic=True)
        assert agent.act(obs, info) == pytest.approx(float(expected[0]), abs=1e-5)
        obs, _, _, _, info = env.step(agent.act(obs, info))


def test_policy_agent_reads_a_zip_without_metadata_off_its_spaces(tmp_path):
    """A plain ``model.save()`` of the default env: the 3-error observation, u_R in m/s."""
    from stable_baselines3 import PPO

    env = gym.make("OMRPathFollow-v0")
    model = PPO("MlpPolicy", env, device="cpu", seed=0)
    model.save(str(tmp_path / "plain.zip"))
    agent = PolicyAgent.load(tmp_path / "plain.zip")
    assert agent.observation == "errors"
    obs, info = env.reset(seed=3)
    expected = float(np.clip(model.predict(obs, deterministic=True)[0][0], 0.0, env.unwrapped.config.u_max))
    assert agent.act(obs, info) == pytest.approx(expected, rel=1e-5)


@pytest.mark.slow
def test_a_worker_pool_kept_across_collects_gives_the_samples_of_one_process():
    from agents.bc import Task, collect, worker_pool

    demo = [Task("eight", 100_000 + k, 60) for k in range(3)] + [Task("circle:0.7", 100_010, 60)]
    again = [Task("random", 100_020 + k, 60) for k in range(3)]
    serial = [collect(tasks, expert="feasible", workers=1) for tasks in (demo, again)]
    with worker_pool(2) as pool:
        pooled = [collect(tasks, expert="feasible", workers=2, pool=pool) for tasks in (demo, again)]
    for a, b in zip(serial, pooled, strict=True):
        np.testing.assert_array_equal(a.observations, b.observations)
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.limits, b.limits)
        np.testing.assert_array_equal(a.episode_costs, b.episode_costs)
    with worker_pool(1) as none:
        assert none is None


def test_behaviour_cloning_reduces_the_loss_on_the_demonstrations():
    from stable_baselines3 import PPO

    from agents.bc import Task, collect, fit_policy

    data = collect(
        [Task("eight", 100_000 + k, 150) for k in range(3)] + [Task("random", 100_010, 150)],
        expert="feasible",
        observation="extended",
        workers=1,
    )
    assert data.observations.shape == (600, 10) and np.all(np.isfinite(data.actions))
    env = gym.make("OMRPathFollow-v0", observation="extended")
    model = PPO("MlpPolicy", env, seed=0, device="cpu")

    def mse():
        import torch

        with torch.no_grad():
            mean = model.policy.get_distribution(torch.as_tensor(data.observations)).distribution.mean
        return float(np.mean((mean.numpy().ravel() - data.actions) ** 2))

    before = mse()
    losses = fit_policy(model.policy, data, epochs=15, seed=0)
    after = mse()
    assert losses[-1] < 0.2 * losses[0]
    assert after < 0.1 * before


@pytest.mark.slow
def test_demonstrations_record_the_limit_and_the_label_margin_keeps_the_fit_inside_it():
    from stable_baselines3 import PPO

    from agents.bc import Task, collect, fit_policy
    from omr_gym.guard import GUARD_MARGIN

    data = collect(
        [Task("eight", 100_000 + k, 150) for k in range(8)], expert="feasible", observation="extended", workers=1
    )
    # The extended observation's last entry is the largest feasible u_R over u_ref = 0.2 m/s.
    np.testing.assert_allclose(data.limits, 0.2 * data.observations[:, -1].astype(float), rtol=1e-6)
    assert np.all(data.actions <= data.limits)
    at_limit = data.actions >= data.limits * (1 - 2 * GUARD_MARGIN)  # FS rides the guarded limit
    assert 40 <= at_limit.sum() < len(data)  # the transients from the random starts ride the limit

    def fitted(margin):
        import torch

        env = gym.make("OMRPathFollow-v0", observation="extended")
        model = PPO(
            "MlpPolicy", env, seed=0, device="cpu", policy_kwargs={"net_arch": [64, 64], "activation_fn": torch.nn.ReLU}
        )
        fit_policy(model.policy, data, epochs=60, batch_size=64, seed=0, label_margin=margin, value_weight=0.0)
        agent = PolicyAgent(model, "extended", guard=False)
        return np.array([agent.action(o) for o in data.observations]) / data.limits

    # Plain labels: the fit rides the limit and about half of those samples land over it.
    plain = fitted(0.0)[at_limit]
    assert 0.98 < np.median(plain) < 1.02 and np.mean(plain > 1.0) > 0.2
    # A 10 % margin: the fit sits about 10 % inside the limit, (almost) never over it.
    margined = fitted(0.1)[at_limit]
    assert 0.87 < np.median(margined) < 0.93 and np.mean(margined > 1.0) < 0.05
    with pytest.raises(ValueError, match="label_margin"):
        fit_policy(
            PPO("MlpPolicy", gym.make("OMRPathFollow-v0", observation="extended")).policy,
            data,
            epochs=1,
            label_margin=1.0,
        )


def test_args_validate_the_new_options():
    from harness.train_options import TrainOptions
    from harness.training import parse_args

    args = parse_args(["--label-margin", "0.03", "--activation", "tanh", "--ppo-guard", "--limit-weight", "2"])
    assert (args.label_margin, args.activation, args.ppo_guard, args.limit_weight) == (0.03, "tanh", True, 2.0)
    args.validate()
    bad_values = (
        {"activation": "gelu"},
        {"label_margin": -0.1},
        {"label_margin": 1.0},
        {"limit_weight": -1.0},
        {"bc_batch_size": 0},
        {"bc_learning_rate": 0.0},
    )
    for bad in bad_values:
        with pytest.raises(ValueError):
            TrainOptions(**bad)


@pytest.mark.skipif(not SHIPPED.is_file(), reason="models/ppo_omr.zip is not there")
def test_shipped_model_against_mpc15_on_the_paper_scenario():
    pytest.importorskip("agents.mpc")
    from harness.policy_eval import mpc_reference, paper_episode

    agent = PolicyAgent.load(SHIPPED)
    assert agent.guard
    mpc = mpc_reference(agent.observation)
    # With the guard (as shipped) and without it: the raw network must respect the wheel limit itself.
    for guard in (True, False):
        policy = paper_episode(PolicyAgent.load(SHIPPED, guard=guard), agent.observation)
        assert policy["steps"] == 1200 and not policy["terminated"]
        assert policy["cost"] <= 1.01 * mpc["cost"], (guard, policy)
        assert policy["travel"] >= 0.97 * mpc["travel"], (guard, policy)
        assert policy["saturated"] == 0, (guard, policy)


# ----------------------------------------------------------------------------- the command line
BAD_OPTIONS = [
    (["--gamma", "2"], "--gamma must lie in (0, 1], got 2.0"),
    (["--gamma", "0"], "--gamma must lie in (0, 1]"),
    (["--gae-lambda", "0"], "--gae-lambda must lie in (0, 1]"),
    (["--clip-range", "-1"], "--clip-range must be positive, got -1.0"),
    (["--net-arch", "0"], "--net-arch must be positive layer sizes, got [0]"),
    (["--net-arch", "64", "-3"], "--net-arch must be positive layer sizes, got [64, -3]"),
    (["--learning-rate=-1e-4"], "--learning-rate must be positive, got -0.0001"),
    (["--learning-rate", "nan"], "--learning-rate must be finite, got nan"),
    (["--learning-rate", "inf"], "--learning-rate must be finite"),
    (["--seed", "-1"], "--seed must be a non-negative integer, got -1"),
    (["--seed", "4294967296"], "--seed must be below 2**32"),
    (["--batch-size", "8192"], "--batch-size 8192 exceeds a PPO rollout, n_steps * num_envs = 256 * 16 = 4096"),
    (["--batch-size", "1"], "--batch-size must be at least 2"),
    (["--num-envs", "0"], "--num-envs must be a positive integer"),
    (["--total-timesteps", "-5"], "--total-timesteps must be a non-negative integer"),
    (["--label-margin", "1"], "--label-margin must lie in [0, 1)"),
    (["--wheel-penalty", "nan"], "--wheel-penalty must be finite"),
    (["--log-std-init", "inf"], "--log-std-init must be finite"),
    (["--bc-epochs", "0"], "--bc-epochs must be a positive integer"),
    (["--activation", "gelu"], "--activation must be one of relu, tanh; got 'gelu'"),
    (["--expert", "mpc7"], "--expert must be one of mpc15, mpc3, oracle, feasible; got 'mpc7'"),
    (["--paths", "square"], "--paths must be one of eight, circle, circles, random, mix; got 'square'"),
    (["--observation", "pixels"], "--observation must be one of errors, extended, extended+history; got 'pixels'"),
    (["--observation", "extended+history", "--ppo-guard"], "--ppo-guard: the guard inside PPO's env would change"),
    (["--error-history", "4"], "--error-history: the past errors follow the command history"),
    (["--observation", "extended+history", "--error-history", "21"], "--error-history must be at most 20"),
    (["--expert", "oracle", "--expert-lookahead"], "--expert-lookahead: the oracle MPC predicts through the delay"),
    (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
]


@pytest.mark.parametrize(("argv", "message"), BAD_OPTIONS, ids=[" ".join(a) for a, _ in BAD_OPTIONS])
def test_a_bad_option_exits_2_with_one_line_before_anything_is_written(tmp_path, capsys, argv, message):
    from harness.training import main

    out = tmp_path / "runs"
    try:
        status = main([*argv, "--output-dir", str(out)])
    except SystemExit as exc:  # argparse's own errors (a value of the wrong type)
        status = exc.code
    err = capsys.readouterr().err
    assert status == 2
    assert err.startswith("train.py: error: ") and err.count("\n") == 1, err
    assert message in err
    assert not out.exists()


def test_an_output_dir_under_a_file_is_refused(tmp_path, capsys):
    from harness.training import main

    (tmp_path / "file").write_text("")
    assert main(["--output-dir", str(tmp_path / "file" / "runs")]) == 2
    assert "--output-dir" in capsys.readouterr().err


def test_help_lists_every_option_with_its_default(capsys):
    from harness.train_options import TrainOptions
    from harness.training import build_parser

    text = build_parser().format_help()
    for name in TrainOptions.__dataclass_fields__:
        if name != "extra":
            assert "--" + name.replace("_", "-") in text
    assert "(default: 50000)" in text and "(default: 64 64)" in text and "(default: mpc15)" in text
    assert "--no-guard" in text


def test_options_round_trip_through_args_json_and_read_legacy_runs():
    from harness.train_options import Activation, Paths, TrainOptions

    options = TrainOptions(paths="circles", activation="tanh", net_arch=[32, 16])
    assert options.paths is Paths.CIRCLES and options.activation is Activation.TANH and options.net_arch == (32, 16)
    saved = json.loads(json.dumps(options.to_json()))
    assert saved["paths"] == "circles" and saved["net_arch"] == [32, 16]
    assert TrainOptions.from_json(saved) == options
    added = ("activation", "label_margin", "limit_weight", "ppo_guard", "bc_batch_size", "bc_learning_rate")
    legacy = {k: v for k, v in saved.items() if k not in added}
    old = TrainOptions.from_json(legacy)
    assert (old.activation, old.label_margin, old.limit_weight, old.ppo_guard) == ("tanh", 0.0, 0.0, True)
    assert (old.bc_batch_size, old.bc_learning_rate) == (256, 1e-3)


def _fake_run(tmp_path, total, steps, **changes):
    """A run directory with args.json (``total`` PPO steps) and a checkpoint at ``steps``."""
    from stable_baselines3 import PPO

    from agents.policy import save_policy
    from harness.train_options import TrainOptions

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    options = TrainOptions(total_timesteps=total, output_dir=str(tmp_path), **changes)
    (run_dir / "args.json").write_text(json.dumps(options.to_json()))
    model = PPO("MlpPolicy", gym.make("OMRPathFollow-v0", observation="extended"), n_steps=64, device="cpu")
    model.num_timesteps = steps
    return save_policy(model, run_dir / "checkpoints" / f"ppo_{steps}_steps.zip", "extended", True)


def test_resume_refuses_the_options_it_cannot_honour(tmp_path, capsys):
    from harness.training import main

    checkpoint = _fake_run(tmp_path, 4096, 1024)
    assert main(["--resume", str(checkpoint), "--num-envs", "4", "--learning-rate", "1e-3"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "train.py: error: --resume continues the run with its own options, so --learning-rate, --num-envs "
        "cannot be given with it (only --total-timesteps and --progress/--no-progress)\n"
    )


def test_resume_continues_to_the_saved_total_unless_told(tmp_path, capsys):
    from harness.pipeline import Resume
    from harness.training import main, parse_command

    checkpoint = _fake_run(tmp_path, 4096, 1024)
    plan = parse_command(["--resume", str(checkpoint)])
    assert isinstance(plan, Resume) and plan.timesteps == 1024 and plan.options.total_timesteps == 4096
    assert plan.run_dir == checkpoint.parent.parent
    assert parse_command(["--resume", str(checkpoint), "--total-timesteps", "8192"]).options.total_timesteps == 8192
    assert main(["--resume", str(checkpoint), "--total-timesteps", "512"]) == 2
    assert "--total-timesteps 512 is below the checkpoint's 1024 steps" in capsys.readouterr().err


def test_resume_refuses_a_run_already_past_its_total_and_damaged_files(tmp_path, capsys):
    from harness.training import main

    checkpoint = _fake_run(tmp_path, 512, 1024)
    assert main(["--resume", str(checkpoint)]) == 2
    assert "the run's total of 512 steps is below the checkpoint's 1024 steps" in capsys.readouterr().err
    args_file = checkpoint.parent.parent / "args.json"
    args_file.write_text(json.dumps({**json.loads(args_file.read_text()), "gamma": 2.0}))
    assert main(["--resume", str(checkpoint), "--total-timesteps", "2048"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("train.py: error: --resume: ") and "gamma must lie in (0, 1]" in err
    assert main(["--resume", str(tmp_path / "missing.zip")]) == 2
    assert "no checkpoint file at" in capsys.readouterr().err
    (tmp_path / "run" / "broken.zip").write_bytes(b"")
    assert main(["--resume", str(tmp_path / "run" / "broken.zip")]) == 2
    assert "is not a Stable-Baselines3 model zip" in capsys.readouterr().err


class _InterruptedSave:
    """A model whose save is cut short after writing part of the file."""

    def __init__(self, model):
        self.model = model

    def __getattr__(self, name):
        return getattr(self.model, name)

    def save(self, path):
        Path(path).write_bytes(b"partial")
        raise KeyboardInterrupt


def test_save_policy_is_atomic_under_a_unique_temporary_name(tmp_path):
    from stable_baselines3 import PPO

    from agents.policy import save_policy

    model = PPO("MlpPolicy", gym.make("OMRPathFollow-v0"), n_steps=64, device="cpu")
    target = save_policy(model, tmp_path / "m.zip", "errors", guard=False, stage="test")
    before = target.read_bytes()

    with pytest.raises(KeyboardInterrupt):
        save_policy(_InterruptedSave(model), target, "errors", guard=False)
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.zip"]  # no temporary file left
    assert read_metadata(target)["stage"] == "test"


#: A PPO run that checkpoints every 1024 steps and does not end before it is stopped.
TRAIN = ["--total-timesteps", "30000", "--num-envs", "4", "--n-steps", "64", "--batch-size", "64"]
TRAIN += ["--eval-freq", "100000", "--checkpoint-freq", "1024", "--no-progress"]


@needs_signals
@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    ("signum", "group", "twice"),
    [(signal.SIGINT, True, True), (signal.SIGTERM, False, False)],  # a double Ctrl-C; a scheduler's SIGTERM
    ids=["ctrl-c-twice", "sigterm"],
)
def test_a_stop_during_ppo_saves_a_checkpoint_that_resumes_to_the_saved_total(tmp_path, signum, group, twice):
    """A double Ctrl-C to the process group, and a scheduler's SIGTERM to the process, whose checkpoint is resumed."""
    args = [*TRAIN, "--total-timesteps", "4096", "--expert", "feasible", "--bc-episodes", "0"]
    run = CliRun("train.py", [*args, "--output-dir", str(tmp_path / "runs")], tmp_path / "tmp")
    run.wait_for(lambda: run.printed("checkpoint: "), "the first periodic checkpoint (PPO is running)", timeout=300)
    run.signal(signum, group)
    if twice:
        time.sleep(0.05)  # the checkpoint is being written
        try:
            run.signal(signum, group)
        except ProcessLookupError:
            pass
    stopped = run.stopped()
    check_stopped(stopped, signum, f"train.py: {reason(signum)}")
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert not (run_dir / "ppo_omr.zip").exists()
    periodic = run_dir / "checkpoints" / "ppo_1024_steps.zip"
    (interrupted,) = (run_dir / "checkpoints").glob("ppo_interrupted_*_steps.zip")
    assert f"continue with --resume {interrupted}" in stopped.stdout
    for checkpoint in (periodic, interrupted):
        agent = PolicyAgent.load(checkpoint)
        assert agent.observation == "extended" and agent.guard
    steps = read_metadata(interrupted)["timesteps"]
    assert read_metadata(interrupted)["stage"] == "interrupted" and 1024 <= steps < 4096
    assert not [p for p in run_dir.rglob(".*") if p.is_file()]  # no temporary file left
    if signum == signal.SIGINT:
        return  # the resume is the same after either signal: run it once

    resumed = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "--resume", str(interrupted), "--no-progress"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert resumed.returncode == 0, resumed.stdout + resumed.stderr
    assert f"resuming from step {steps} of 4096" in resumed.stdout
    final = read_metadata(run_dir / "ppo_omr.zip")
    assert 4096 <= final["timesteps"] < 4096 + 4 * 64  # the saved total, to the rollout it falls in
    args_json = json.loads((run_dir / "args.json").read_text())
    assert args_json["total_timesteps"] == 4096 and args_json["extra"]["resumed"][0]["timesteps"] == steps


@needs_signals
@pytest.mark.timeout(120)
def test_train_stopped_during_its_imports_exits_143_with_one_line(tmp_path):
    run = CliRun("train.py", [*TRAIN, "--bc-episodes", "0", "--output-dir", str(tmp_path / "runs")], tmp_path / "tmp")
    run.wait_for(run.handler_installed, "the signal handler")
    run.signal(signal.SIGTERM, group=False)
    stopped = run.stopped()
    check_stopped(stopped, signal.SIGTERM, "train.py: terminated (SIGTERM)")
    assert not (tmp_path / "runs").exists()  # stopped before the run directory


@needs_signals
@pytest.mark.skipif(not HAS_GCC, reason="needs gcc (the MPC's compiled model)")
@pytest.mark.slow  # the MPC's demonstrations in two spawned workers
@pytest.mark.timeout(300)
def test_ctrl_c_while_the_demonstration_workers_compile_stops_them_all(tmp_path):
    args = [*TRAIN, "--bc-episodes", "4", "--expert", "mpc15", "--workers", "2", "--output-dir", str(tmp_path / "runs")]
    run = CliRun("train.py", args, tmp_path / "tmp")
    run.wait_for(lambda: len(run.workers()) >= 2 and run.compiling(), "the workers compiling")
    run.signal(signal.SIGINT, group=True)
    stopped = run.stopped()
    check_stopped(stopped, signal.SIGINT, "train.py: interrupted")
    (run_dir,) = (tmp_path / "runs").iterdir()
    assert not (run_dir / "checkpoints").exists()  # before PPO: nothing to resume


def test_ppo_never_trains_on_an_evaluation_start_even_after_sb3_reseeds_its_env(tmp_path):
    """SB3's ``PPO(seed=s)`` calls ``env.seed(s)``: the training env must still start from seeds >= PPO_SEED."""
    from harness.pipeline import PPO_SEED, make_ppo, make_vec_env
    from harness.train_options import TrainOptions

    options = TrainOptions(num_envs=4, paths="eight", seed=2)
    env = make_vec_env(options)
    make_ppo(options, env, tmp_path)  # re-seeds env with the model's seed, 2
    obs = env.reset()
    for i in range(options.num_envs):
        single = gym.make(ENV_ID, path="eight", observation="extended")
        start, _ = single.reset(seed=PPO_SEED + 1000 * options.seed + i)
        np.testing.assert_array_equal(obs[i], start)
        evaluation, _ = single.reset(seed=i)  # what sub-env i started from before
        assert not np.array_equal(obs[i], evaluation)


def test_validation_starts_are_fresh_far_where_asked_and_the_score_is_the_episode_cost():
    from stable_baselines3 import PPO

    from harness.train_options import TrainOptions
    from harness.validation_set import VALIDATION_SEED, validation_cost

    assert VALIDATION_SEED >= 100_000  # above every evaluation seed, apart from the training seeds
    env = gym.make(ENV_ID, observation="extended")
    model = PPO("MlpPolicy", env, policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
    options = TrainOptions(paths="circle", progress=False)
    near = validation_cost(model.policy, options, episodes=4, far_share=0.0, steps=50)
    far = validation_cost(model.policy, options, episodes=4, far_share=0.5, steps=50)
    again = validation_cost(model.policy, options, episodes=4, far_share=0.5, steps=50)
    assert near["episodes"] == 4 and far == again  # deterministic
    assert far["cost"] > near["cost"]  # two of the four starts moved 0.5-1.0 m further out
    # Sub-env 1 is never far: its episode is the single env's from seed VALIDATION_SEED + 1.
    one = validation_cost(model.policy, options, episodes=2, far_share=0.0, steps=50)
    from agents.mlp import forward, numpy_mlp

    layers, costs = numpy_mlp(model.policy), []
    for k in range(2):
        single = gym.make(ENV_ID, observation="extended", path="circle", saturation="clip", max_episode_steps=50)
        obs, _ = single.reset(seed=VALIDATION_SEED + k)
        total = 0.0
        for _ in range(50):
            u = float(np.clip(forward(layers, obs.astype(np.float64))[0], 0.0, 0.4))
            obs, reward, terminated, truncated, _ = single.step(np.array([u], dtype=np.float32))
            total -= reward
            if terminated or truncated:
                break
        costs.append(total)
    assert one["cost"] == pytest.approx(np.mean(costs), rel=1e-5)


def test_select_on_validation_ends_with_the_best_scored_weights(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from harness.callbacks import SelectOnValidation

    env = gym.make(ENV_ID, observation="extended")
    model = PPO(
        "MlpPolicy",
        env,
        n_steps=64,
        batch_size=64,
        learning_rate=1e-2,
        policy_kwargs={"net_arch": [8]},
        seed=0,
        device="cpu",
    )
    start = {k: v.clone() for k, v in model.policy.state_dict().items()}
    calls = []

    def score(policy):  # the starting weights score best, every later one worse
        calls.append(1)
        return {"cost": float(len(calls))}

    select = SelectOnValidation(64, score, tmp_path / "validation.json")
    model.learn(256, callback=select)
    assert len(calls) >= 3
    assert any(not torch.equal(start[k], v) for k, v in select.model.policy.state_dict().items()) is False
    saved = json.loads((tmp_path / "validation.json").read_text())
    assert saved["selected"]["timesteps"] <= 1 and len(saved["scores"]) == len(calls)
