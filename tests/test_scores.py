"""Bring your own agent: evaluate.py --policy / --agent / --suite and harness.scores.score.

Any SB3 zip (a plain model.save() included) and any Python controller are scored beside MPC15,
checked on the env before any rollout, ranked within the wheel limit (behind the guard when
they break it) and raw; the seed grammar, the suites, the progress lines.
"""

from __future__ import annotations

import importlib.util
import io
import json
import re
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from cli_signals import PROGRESS_LINE, messages, run_evaluate

import omr_gym  # noqa: F401
from agents.policy import PolicyAgent
from harness import baselines, grid, suites
from harness.grid import Progress, run_grid
from harness.scores import score
from harness.settings import EvaluationError, build_config
from harness.suites import SUITES, parse_seeds
from omr_gym import ENV_ID

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "evaluate.py"

#: A user's controllers, written into a test's folder and put on PYTHONPATH.
CONTROLLERS = '''
from agents.constant import ConstantSpeedAgent


def fast():
    """No argument: constant 0.3 m/s, above the largest feasible speed in the eight's turns."""
    return ConstantSpeedAgent(0.3)


class Cruise:
    """Given the env: u_ref, read from its configuration."""

    def __init__(self, env):
        self.u = env.unwrapped.config.u_ref

    def reset(self):
        pass

    def act(self, obs, info):
        return self.u


def not_a_controller():
    return 42
'''


@pytest.fixture(scope="module")
def plain_zip(tmp_path_factory) -> Path:
    """A PPO trained for a few hundred steps and saved by a plain model.save(): no project metadata."""
    from stable_baselines3 import PPO

    env = gym.make(ENV_ID, action_scale="unit", observation="extended")
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=1, policy_kwargs={"net_arch": [16]}, seed=0)
    model.learn(256)
    path = tmp_path_factory.mktemp("zips") / "my_ppo.zip"
    model.save(str(path))
    return path


@pytest.fixture
def controllers(tmp_path) -> dict[str, str]:
    (tmp_path / "my_controllers.py").write_text(CONTROLLERS)
    return {"PYTHONPATH": str(tmp_path)}


# --------------------------------------------------------------------------- evaluate.py --policy
def test_a_plain_ppo_zip_is_scored_beside_mpc15(plain_zip, tmp_path):
    out = tmp_path / "out"
    proc = run_evaluate("--policy", str(plain_zip), "--agents", "MPC15", "--seeds", "3-4", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["kind"] == "scores" and doc["suite"] == "custom"
    assert doc["starts"] == [["eight", 3], ["eight", 4]] and doc["reset_seeds"] == [3, 4]
    assert set(doc["agents"]) == {"my_ppo", "MPC15"}
    for entry in doc["agents"].values():
        assert entry["saturated_steps"] >= 0 and entry["limit_excess"] >= 0.0
        assert [e["seed"] for e in entry["episodes"]] == [3, 4]
    mine = doc["agents"]["my_ppo"]
    assert mine["kind"] == "policy" and mine["source"] == str(plain_zip)
    assert (mine["limit_excess"] > 0) == (mine["saturated_steps"] > 0)
    assert doc["agents"]["MPC15"]["saturated_steps"] == 0 and doc["agents"]["MPC15"]["ratio_to_reference"] == 1.0
    # the printed tables: both rankings, both agents, the violation and excess columns
    assert proc.stdout.count("| Violations (steps) |") == 2 and proc.stdout.count("| Limit excess (m/s·s) |") == 2
    rows = [ln for ln in proc.stdout.splitlines() if re.match(r"\| \d+ \| ", ln)]
    assert sorted(ln.split(" | ")[1] for ln in rows[2:]) == ["MPC15", "my_ppo"]  # the raw table
    assert (out / "scores.md").read_text().count("| Rank | Agent |") == 2


def test_a_bad_zip_exits_2_before_any_rollout(tmp_path):
    bad = tmp_path / "bad.zip"
    bad.write_text("not a zip\n")
    pendulum = tmp_path / "pendulum.zip"
    from stable_baselines3 import PPO

    PPO("MlpPolicy", gym.make("Pendulum-v1"), n_steps=64, batch_size=64).save(str(pendulum))
    models = tmp_path / "models"
    models.mkdir()
    (models / "ppo_omr.zip").write_bytes(bad.read_bytes())
    for args, message in [
        (["--policy", str(bad)], f"--policy {bad}: {bad} is not a zip file (an SB3 save)"),
        (["--policy", f"mine={tmp_path / 'missing.zip'}"], "does not exist; --policy takes a Stable-Baselines3 zip"),
        (["--policy", str(pendulum)], "action space is [-2, 2], not u_R in [0, 0.4] m/s"),
        (["--models", str(models), "--agents", "PPO,MPC15"], "agent PPO ("),  # the catalogue's zips are checked too
    ]:
        if "--agents" not in args:
            args += ["--agents", "MPC15"]
        # MPC15 over 20 seeds would take minutes: the refusal comes before any rollout.
        proc = run_evaluate(*args, "--seeds", "20", "--out", str(tmp_path / "never"))
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], proc.stderr
        assert not (tmp_path / "never").exists()


# --------------------------------------------------------------------------- evaluate.py --agent
@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("nosuch.mod:f", "cannot import 'nosuch.mod': no module named 'nosuch'"),
        ("my_controllers:nothing", "module 'my_controllers' has no attribute 'nothing'"),
        ("my_controllers:not_a_controller", "returned a int, which has no reset() and no act()"),
        ("my_controllers", "'my_controllers' is not an entry point: expected package.module:callable"),
    ],
)
def test_a_bad_agent_exits_2_naming_it(controllers, tmp_path, spec, message):
    proc = run_evaluate("--agent", spec, "--seeds", "20", "--out", str(tmp_path / "never"), env=controllers)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("evaluate.py: error: ") and message in lines[0], proc.stderr
    assert not (tmp_path / "never").exists()


def test_a_controller_module_is_scored_and_a_clipping_agent_is_ranked_behind_the_guard(controllers, tmp_path):
    out = tmp_path / "out"
    proc = run_evaluate(
        "--agent", "Fast=my_controllers:fast", "--agent", "my_controllers:Cruise", "--suite", "paper",
        "--workers", "2", "--out", str(out), env=controllers,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["suite"] == "paper" and doc["starts"] == [["eight", None]] and doc["scenario"] == "paper"
    agents = doc["agents"]
    assert list(agents) == ["Fast", "Cruise", "MPC15"]
    assert agents["Cruise"]["source"] == "my_controllers:Cruise"
    # Cruise is VC by another name (u_ref from the env, clipped): the factory was given the env.
    assert agents["Cruise"]["saturated_steps"] == 9 and agents["Cruise"]["breaks_limit"]
    fast, mpc = agents["Fast"], agents["MPC15"]
    assert fast["breaks_limit"] and fast["saturated_steps"] > agents["Cruise"]["saturated_steps"] > 0
    assert fast["limit_excess"] > agents["Cruise"]["limit_excess"] > 0.0
    assert fast["guarded"]["saturated_steps"] == 0 and fast["guarded"]["limit_excess"] == 0.0
    assert not mpc["breaks_limit"] and mpc["guarded"] is None
    # Raw, clipping at 0.3 m/s beats the MPC; behind the guard it does not.
    assert fast["episode_cost"] < mpc["episode_cost"] < fast["guarded"]["episode_cost"]
    assert doc["ranking"]["raw"][:2] == ["Fast", "MPC15"]
    assert doc["ranking"]["within_limit"][:2] == ["MPC15", "Fast (guarded)"]
    within = proc.stdout[: proc.stdout.index("### Raw")]
    assert re.search(r"^\| 1 \| MPC15 \|", within, re.M) and re.search(r"^\| \d \| Fast \(guarded\) \|", within, re.M)


def test_a_suite_writes_its_name_and_starts(controllers, tmp_path):
    out = tmp_path / "out"
    args = ["--agent", "my_controllers:Cruise", "--suite", "heldout", "--reference", "FS", "--episode-seconds", "0.5"]
    proc = run_evaluate(*args, "--workers", "2", "--out", str(out), env=controllers)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["suite"] == "heldout" and doc["reference"] == "FS"
    assert doc["starts"] == [[path, seed] for path in ("eight", "circle", "random") for seed in range(20)]
    assert set(doc["agents"]["Cruise"]["per_path"]) == {"eight", "circle", "random"}
    assert len(doc["agents"]["FS"]["episodes"]) == 60
    proc = run_evaluate(*args, "--seeds", "3", "--out", str(tmp_path / "never"), env=controllers)
    assert proc.returncode == 2 and "do not combine it with --seeds" in proc.stderr


# --------------------------------------------------------------------------- seeds and suites
@pytest.mark.parametrize(
    ("value", "seeds"),
    [
        ("7000-7002", (7000, 7001, 7002)),
        ("3,5,9", (3, 5, 9)),
        ("3", (0, 1, 2)),
        ("0", ()),
        (" 4 - 4 ", (4,)),
        (2, (0, 1)),
        ([9, 4], (9, 4)),
    ],
)
def test_the_seed_grammar(value, seeds):
    assert parse_seeds(value) == seeds


@pytest.mark.parametrize("value", ["5-2", "x", "-2", "3,,4", "3,3", "1.5", "", True, -1, 1.5, [], [1, -1], [2, 2]])
def test_bad_seeds_are_refused_in_one_line(value):
    with pytest.raises(ValueError, match=r"^seeds must be a non-negative integer N .*, got ") as info:
        parse_seeds(value)
    assert "\n" not in str(info.value)
    with pytest.raises(EvaluationError):
        build_config(agents=["NC"], seeds=value)


def test_the_suites_are_the_protocols_the_tables_use():
    assert suites.HELD_OUT_PATHS is baselines.HELD_OUT_PATHS and suites.HELD_OUT_SEEDS is baselines.HELD_OUT_SEEDS
    held = SUITES["heldout"]
    assert held.starts == [(p, s) for p in ("eight", "circle", "random") for s in range(20)]
    assert SUITES["paper"].starts == [("eight", None)]
    realistic = SUITES["realistic"]  # docs/robustness.md: --perturbation realistic --path eight,random --seeds 50
    assert (realistic.paths, realistic.seeds, realistic.perturbation) == (
        ("eight", "random"),
        tuple(range(50)),
        "realistic",
    )
    assert all(s.reference == "MPC15" for s in SUITES.values())
    # never a training reset: train.py and the validation draw from 100000 on, the recipes seed 1000 + i
    from harness.validation_set import VALIDATION_SEED

    assert max(max(s.seeds, default=0) for s in SUITES.values()) < min(VALIDATION_SEED, baselines.train_seed(0))


# --------------------------------------------------------------------------- from Python
class Slow:
    """A controller object passed from Python (it runs in this process)."""

    def __init__(self, speed):
        self.speed = speed
        self.resets = 0

    def reset(self):
        self.resets += 1

    def act(self, obs, info):
        return self.speed


def test_score_takes_zips_modules_and_live_controllers(plain_zip, controllers, monkeypatch):
    monkeypatch.syspath_prepend(controllers["PYTHONPATH"])
    slow = Slow(0.1)
    doc = score(
        plain_zip, "Mod=my_controllers:Cruise", slow, suite="paper", reference="VC", episode_seconds=2, progress=False
    )
    assert doc["suite"] == "paper" and list(doc["agents"]) == ["my_ppo", "Mod", "Slow", "VC"]
    assert slow.resets >= 2  # the check's step and the episode (guarded runs reset it again)
    assert doc["agents"]["Slow"]["breaks_limit"] is False and doc["agents"]["Slow"]["steps"] == 40
    # the same controller class as a catalogue agent gives the same numbers: one rollout path
    assert doc["agents"]["Mod"]["episode_cost"] == doc["agents"]["VC"]["episode_cost"]
    with pytest.raises(EvaluationError, match=r"controller objects run in this process: pass workers=1"):
        score(slow, suite="paper", workers=2)
    with pytest.raises(EvaluationError, match=r"unknown suite 'nope'; valid choices: paper, heldout, mild"):
        score(slow, suite="nope")


# --------------------------------------------------------------------------- algorithms
def _algorithms():
    from stable_baselines3 import A2C, DDPG

    out = [("A2C", A2C, {}), ("DDPG", DDPG, {"buffer_size": 100})]
    try:
        from sb3_contrib import ARS, TQC, TRPO, CrossQ
    except ImportError:
        return out
    return [
        *out,
        ("TRPO", TRPO, {}),
        ("TQC", TQC, {"buffer_size": 100, "policy_kwargs": {"net_arch": [16]}}),
        ("CrossQ", CrossQ, {"buffer_size": 100, "policy_kwargs": {"net_arch": [16]}}),
        ("ARS", ARS, {}),
    ]


@pytest.mark.parametrize(("name", "cls", "kwargs"), _algorithms(), ids=lambda v: v if isinstance(v, str) else "")
def test_every_algorithm_acts_as_the_library_does(tmp_path, name, cls, kwargs):
    env = gym.make(ENV_ID, action_scale="unit", observation="extended")
    model = cls("MlpPolicy", env, seed=0, device="cpu", **kwargs)
    model.save(str(tmp_path / "m.zip"))
    agent = PolicyAgent.load(tmp_path / "m.zip")
    assert agent.observation == "extended" and agent.action_scale == "unit"
    library = cls.load(str(tmp_path / "m.zip"), device="cpu")
    obs, info = env.reset(seed=3)
    for _ in range(5):
        expected, _ = library.predict(obs, deterministic=True)
        u = agent.act(obs, info)
        assert u == pytest.approx((float(np.clip(expected[0], -1, 1)) + 1.0) * 0.2, abs=1e-5)
        obs, *_, info = env.step(np.array([u / 0.2 - 1.0], np.float32))


def test_a_recurrent_policy_keeps_its_state_through_an_episode_and_resets_it(tmp_path):
    sb3_contrib = pytest.importorskip("sb3_contrib")
    env = gym.make(ENV_ID, observation="extended")
    model = sb3_contrib.RecurrentPPO("MlpLstmPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0)
    model.learn(64)
    model.save(str(tmp_path / "lstm.zip"))
    agent = PolicyAgent.load(tmp_path / "lstm.zip")
    assert agent.recurrent
    obs, info = env.reset(seed=1)
    state, start, theirs, ours, fresh = None, True, [], [], []
    agent.reset()
    for _ in range(6):
        action, state = model.predict(obs, state=state, episode_start=np.array([start]), deterministic=True)
        start = False
        theirs.append(float(action[0]))
        ours.append(agent.act(obs, info))
        stateless, _ = model.predict(obs, state=None, episode_start=np.array([True]), deterministic=True)
        fresh.append(float(stateless[0]))
        obs, *_, info = env.step(action)
    np.testing.assert_allclose(ours, theirs, atol=1e-6)  # the LSTM state carried from step to step
    assert not np.allclose(theirs[1:], fresh[1:], atol=1e-6)  # and it matters
    obs, info = env.reset(seed=1)
    agent.reset()
    assert agent.act(obs, info) == pytest.approx(theirs[0], abs=1e-6)  # reset: the start's state again


# --------------------------------------------------------------------------- progress
def _nap(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_progress_off_a_terminal_is_a_plain_line_every_few_seconds():
    stream = io.StringIO()
    bar = Progress(3, "rollouts", None, stream, interval=0.05)
    time.sleep(0.3)
    bar.update()
    time.sleep(0.3)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert lines and all(PROGRESS_LINE.match(ln) for ln in lines), lines
    assert lines[0].startswith("rollouts 0/3, ") and "left" not in lines[0]
    assert re.fullmatch(r"rollouts 1/3, \d+ s, ~\d+ s left", lines[-1]), lines
    n = len(lines)
    time.sleep(0.2)
    assert len(stream.getvalue().splitlines()) == n  # closed: no more lines


@pytest.mark.parametrize("workers", [1, 2])
def test_the_grid_prints_its_progress_lines_in_the_serial_and_pool_paths(monkeypatch, capsys, workers):
    monkeypatch.setattr(grid, "PROGRESS_SECONDS", 0.05)
    assert run_grid(_nap, [0.3, 0.3, 0.3], workers=workers) == [0.3, 0.3, 0.3]
    err = capsys.readouterr().err.splitlines()
    assert err and all(PROGRESS_LINE.match(ln) for ln in err), err
    assert any(ln.startswith(("rollouts 1/3", "rollouts 2/3")) for ln in err), err


def test_progress_without_its_thread_prints_when_polled():
    stream = io.StringIO()
    bar = Progress(2, "rollouts", None, stream, interval=0.05, threaded=False)
    bar.poll()
    assert stream.getvalue() == ""  # the interval has not passed
    time.sleep(0.1)
    bar.update()
    assert stream.getvalue().splitlines() == [bar.line()] and bar.line().startswith("rollouts 1/2, ")
    time.sleep(0.1)
    bar.close()
    bar.poll()
    assert len(stream.getvalue().splitlines()) == 1  # closed: no more lines


@pytest.mark.slow  # a private Ray instance
@pytest.mark.timeout(240)
@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray is not installed (the [cluster] extra)")
def test_the_grid_prints_its_progress_lines_on_ray(monkeypatch, capsys):
    monkeypatch.setattr(grid, "PROGRESS_SECONDS", 0.05)
    config = build_config(agents=["VC"], seeds=3, episode_seconds=10)
    tasks = [grid.Task(config.agents[0], config, seed, False) for seed in config.seeds]
    results = run_grid(grid._run_task, tasks, workers=2, ray_address="local")
    assert [r.metrics["steps"] for r in results] == [200, 200, 200]
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("rollouts ")]
    assert err and all(PROGRESS_LINE.match(ln) for ln in err), err
    assert err[0].startswith("rollouts 0/3, "), err  # while the first tasks run (Ray's workers start in seconds)


def test_messages_leave_out_the_progress_lines():
    assert messages("rollouts 0/4, 5 s\nrollouts 1/4, 10 s, ~30 s left\nevaluate.py: interrupted\n") == [
        "evaluate.py: interrupted"
    ]


def test_a_constant_agent_over_the_limit_is_guarded_in_the_robustness_table(tmp_path):
    out = tmp_path / "out"
    proc = run_evaluate(
        "--agents", "NC,FS", "--perturbation", "nominal", "--reference", "FS", "--episode-seconds", "3",
        "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "robustness_table.json").read_text())
    cells = {c["agent"]: c for c in doc["cells"]}
    assert cells["NC"]["saturated_steps"]["mean"] == 8 and cells["NC"]["limit_excess"]["mean"] > 0
    assert cells["NC"]["guarded"] is not None and cells["FS"]["guarded"] is None
    assert cells["NC"]["guarded"]["saturated_steps"]["mean"] == 0
    # NC (u_ref) behind the guard commands FS's speeds, within the limit: its guarded cell is FS's.
    np.testing.assert_allclose(cells["NC"]["guarded"]["episode_cost"]["values"], cells["FS"]["episode_cost"]["values"])
    assert cells["NC"]["rank"]["raw"] == 1 and cells["FS"]["rank"]["raw"] == 2  # unlimited NC is faster
    within = proc.stdout[: proc.stdout.index("Raw:")]
    assert re.search(r"^\| \d \| NC \(guarded\) \| ", within, re.M) and "| NC |" not in within
    assert proc.stdout.count("Limit excess (m/s·s)") == 2
