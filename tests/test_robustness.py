"""The robustness evaluation: metrics on the true state, the paired statistics, the table and
the sweep from evaluate.py, and the grid on Ray against the process pool."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from cli_signals import messages, run_evaluate
from scipy import stats

import omr_gym  # noqa: F401
from agents.constant import ConstantSpeedAgent
from harness.catalogue import AgentSpec
from harness.grid import RolloutError, Task, run_grid
from harness.robustness import DEFAULT_SCALES, paired_difference
from harness.settings import build_config
from omr_gym.metrics import EpisodeRecorder
from omr_gym.rollout import rollout

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "evaluate.py"
HAS_RAY = importlib.util.find_spec("ray") is not None
HAS_MPC = importlib.util.find_spec("agents.mpc") is not None


# --------------------------------------------------------------------------- true-state metrics
def _record(env: gym.Env, u_R: float, steps: int, strip_truth: bool = False):
    """Run a constant u_R; returns the recorder and every info (the reset's first)."""
    _, info = env.reset(seed=3)
    infos = [info]
    rec = EpisodeRecorder(0.2)
    rec.reset({k: v for k, v in info.items() if k != "truth"} if strip_truth else info)
    rewards = []
    for _ in range(steps):
        _, r, term, trunc, info = env.step(np.array([u_R]))
        infos.append(info)
        rewards.append(r)
        rec.step(info["action"], r, {k: v for k, v in info.items() if k != "truth"} if strip_truth else info, 0.05)
        if term or trunc:
            break
    return rec, infos, np.array(rewards)


def test_metrics_come_from_the_truth_on_a_perturbed_episode():
    env = gym.make("OMRPathFollow-v0", saturation="clip", perturbation="harsh", perturbation_scale=1.5)
    rec, infos, rewards = _record(env, 0.3, 200)
    env.close()
    m = rec.metrics()
    truth = [i["truth"] for i in infos]
    e = np.array([t["tracking_errors"] for t in truth])
    body = np.array([t["body_velocity"] for t in truth[1:]])
    speed = np.hypot(body[:, 0], body[:, 1])
    applied = np.array([t["wheel_speeds_applied"] for t in truth[1:]])
    over_true = [bool(t["saturated"]) for t in truth[1:]]
    assert m.steps == len(infos) - 1 == 200
    assert m.ise_position == pytest.approx(float(np.sum(e[:, 0] ** 2 + e[:, 1] ** 2)), rel=1e-12)
    assert m.mse_position == pytest.approx(float(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)), rel=1e-12)
    assert m.mse_orientation == pytest.approx(float(np.mean(e[:, 2] ** 2)), rel=1e-12)
    assert m.mse_velocity == pytest.approx(float(np.mean((speed - 0.2) ** 2)), rel=1e-12)
    assert m.max_wheel_speed == pytest.approx(float(np.max(np.abs(applied))), rel=1e-12)
    assert m.saturated_steps == sum(over_true)
    assert m.episode_cost == pytest.approx(-float(rewards.sum()), rel=1e-12)
    assert m.travel_distance == pytest.approx(infos[-1]["s"] - infos[0]["s"], rel=1e-12)
    # ... and not from the measured keys, which differ under a perturbation:
    e_meas = np.array([i["tracking_errors"] for i in infos])
    assert not np.isclose(m.ise_position, float(np.sum(e_meas[:, 0] ** 2 + e_meas[:, 1] ** 2)), rtol=1e-6)
    over_nominal = sum(bool(i["saturated"]) for i in infos[1:])
    assert m.saturated_steps > over_nominal  # the true limit (battery sag) is below the nominal q_max
    np.testing.assert_array_equal(rec.trace()["errors_measured"], e_meas)


def test_nominal_metrics_are_the_measured_ones_bit_for_bit():
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    with_truth = _record(env, 0.25, 300)[0]
    without = _record(env, 0.25, 300, strip_truth=True)[0]
    env.close()
    assert with_truth.metrics() == without.metrics()  # every field exactly equal
    assert with_truth.metrics().saturated_steps > 0


def test_nominal_preset_gives_the_default_env_metrics():
    agent = ConstantSpeedAgent(0.2)
    default = rollout(gym.make("OMRPathFollow-v0", saturation="scale"), agent, options={"scenario": "paper"})
    nominal = rollout(
        gym.make("OMRPathFollow-v0", saturation="scale", perturbation="harsh", perturbation_scale=0.0),
        agent,
        seed=0,
        options={"scenario": "paper"},
    )
    assert default.metrics == nominal.metrics


# --------------------------------------------------------------------------- paired statistics
def test_paired_difference_matches_scipy_and_a_hand_computation():
    a = np.array([10.0, 12.0, 9.5, 11.0, 13.0])
    b = np.array([9.0, 11.5, 9.0, 10.0, 11.0])
    p = paired_difference(a, b)
    d = a - b  # 1, 0.5, 0.5, 1, 2: mean 1, sample std sqrt(0.375)
    assert p["n"] == 5 and p["mean_difference"] == pytest.approx(1.0)
    half = 2.7764451051977987 * math.sqrt(0.375) / math.sqrt(5)  # t_{0.975, 4}
    assert p["ci95"] == pytest.approx([1.0 - half, 1.0 + half], rel=1e-12)
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert p["ci95"] == pytest.approx([ci.low, ci.high], rel=1e-12)
    assert p["reference_mean"] == pytest.approx(b.mean())
    assert p["relative_percent"] == pytest.approx(100.0 * d.mean() / b.mean())
    assert p["relative_ci95"] == pytest.approx([100.0 * c / b.mean() for c in p["ci95"]])
    one = paired_difference([2.0], [1.0])
    assert one["mean_difference"] == 1.0 and one["ci95"] is None and one["relative_percent"] == 100.0
    with pytest.raises(ValueError, match="equal"):
        paired_difference([1.0, 2.0], [1.0])


# --------------------------------------------------------------------------- the CLI
@pytest.fixture(scope="module")
def table_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust") / "out"
    proc = run_evaluate(
        "--agents", "VC,FS", "--reference", "VC", "--perturbation", "nominal,realistic",
        "--path", "eight", "--path", "random", "--seeds", "3", "--episode-seconds", "2",
        "--workers", "2", "--out", str(out),
    )  # fmt: skip
    return proc, out


def test_cli_robustness_table(table_run):
    proc, out = table_run
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == ["robustness_table.json", "robustness_table.md"]
    doc = json.loads((out / "robustness_table.json").read_text())
    assert doc["reference"] == {"agent": "VC", "perturbation": "same as the row"}
    cells = {(c["path"], c["perturbation"], c["agent"]): c for c in doc["cells"]}
    assert set(cells) == {
        (p, c, a) for p in ("eight", "random") for c in ("nominal", "realistic") for a in ("VC", "FS")
    }
    for (path, condition, _), cell in cells.items():
        cost = cell["episode_cost"]
        assert cell["n"] == 3 and len(cost["values"]) == 3 and cell["steps"] == [40, 40, 40]
        assert cost["mean"] == pytest.approx(np.mean(cost["values"]))
        assert cost["std"] == pytest.approx(np.std(cost["values"], ddof=1))
        ref = cells[(path, condition, "VC")]["episode_cost"]["values"]  # the same robot and seeds
        expected = paired_difference(cost["values"], ref)
        assert cell["paired_vs_reference"]["episode_cost"] == json.loads(json.dumps(expected))
        assert {"mse_position", "travel_distance", "saturated_steps"} <= set(cell)
    for condition in ("nominal", "realistic"):  # the reference against itself
        own = cells[("eight", condition, "VC")]["paired_vs_reference"]["episode_cost"]
        assert own["mean_difference"] == 0.0 and own["ci95"] == [0.0, 0.0]
    fs = cells[("eight", "realistic", "FS")]["paired_vs_reference"]["episode_cost"]
    assert fs["mean_difference"] != 0.0
    perturbed = cells[("eight", "realistic", "VC")]["episode_cost"]["values"]
    assert perturbed != cells[("eight", "nominal", "VC")]["episode_cost"]["values"]
    md = (out / "robustness_table.md").read_text()
    for title in ("### eight, nominal", "### eight, realistic", "### random, nominal", "### random, realistic"):
        assert title in md and title in proc.stdout
    assert "Δ cost vs VC [95 % CI]" in md and f"Run: `{doc['run_id']}`" in md
    assert "Paired with VC on this robot and these seeds." in md


@pytest.mark.slow  # builds an MPC (CasADi): about 8 s
def test_cli_robustness_default_reference_is_mpc15_on_the_same_robot(tmp_path):
    if not HAS_MPC:
        pytest.skip("agents.mpc is not installed")
    out = tmp_path / "out"
    proc = run_evaluate("--agents", "VC", "--perturbation", "mild", "--episode-seconds", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "robustness_table.json").read_text())
    assert doc["reference"]["agent"] == "MPC15" and doc["seeds"] == 0
    assert [(c["agent"], c["perturbation"]) for c in doc["cells"]] == [("VC", "mild"), ("MPC15", "mild")]
    mild = doc["cells"][0]
    assert mild["n"] == 1 and mild["paired_vs_reference"]["episode_cost"]["ci95"] is None


def test_cli_sweep_on_a_tiny_grid(tmp_path):
    out = tmp_path / "sweep"
    proc = run_evaluate(
        "--sweep", "--agents", "NC,VC", "--reference", "VC", "--perturbation", "realistic",
        "--seeds", "2", "--scales", "0,1,2", "--episode-seconds", "2", "--out", str(out),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "robustness_sweep.json").read_text())
    assert doc["scales"] == [0.0, 1.0, 2.0] and doc["reference"] == "VC" and doc["agents"] == ["NC", "VC"]
    points = {(p["agent"], p["scale"]): p for p in doc["points"]}
    assert len(points) == 6
    for scale in doc["scales"]:
        assert points[("VC", scale)]["cost_ratio"]["values"] == [1.0, 1.0]  # the reference against itself
    # scale 0 is the nominal robot: the violation rate is that of the nominal env's episodes
    config = build_config(agents=["VC"], seeds=2, episode_seconds=2)
    from harness.grid import run_episode

    nominal = [run_episode(config.agents[0], config, s, keep_trace=False).metrics for s in (0, 1)]
    assert points[("VC", 0.0)]["violation_rate"]["values"] == [m["saturated_steps"] / m["steps"] for m in nominal]
    band = points[("NC", 2.0)]["cost_ratio"]
    assert band["q25"] <= band["median"] <= band["q75"]
    assert (out / "figures" / "robustness_sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "| Scale | NC | VC |" in (out / "robustness_sweep.md").read_text()


def test_default_sweep_scales_run_from_zero_to_two_in_nine_steps():
    assert DEFAULT_SCALES == (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)


BAD = [
    (["--perturbation", "stormy"], "unknown perturbation 'stormy'; valid choices: nominal, mild, realistic, harsh"),
    (["--perturbation", ","], "no perturbation given"),
    (["--perturbation-scale", "-1"], "perturbation scale must be a non-negative number"),
    (["--perturbation-scale", "nan"], "perturbation scale must be a non-negative number"),
    (["--perturbation", "harsh", "--perturbation-scale", "5"], "bad perturbation scale for 'harsh'"),
    (["--perturbation-scale", "x"], "argument --perturbation-scale: invalid float value"),
    (["--sweep"], "the sweep needs --seeds N with N >= 2"),
    (["--sweep", "--seeds", "2", "--perturbation", "mild,harsh"], "the sweep scales one perturbation preset"),
    (["--sweep", "--seeds", "2", "--scales", "0,a"], "--scales must be comma-separated non-negative numbers"),
    (["--sweep", "--seeds", "2", "--scales", "0,-1"], "perturbation scale must be a non-negative number"),
    (["--sweep", "--seeds", "2", "--scales", "1"], "the sweep needs at least two scales"),
    (["--sweep", "--seeds", "2", "--perturbation-scale", "1"], "--sweep takes its scales from --scales"),
    (["--scales", "0,1"], "--scales needs --sweep"),
    (["--perturbation", "mild", "--reference", "XYZ"], "unknown reference agent 'XYZ'"),
    (["--path", "eight,"], "--path has an empty entry"),
    (["--path", "eight,eigth"], "unknown path 'eigth'"),
    (["--ray-address", ""], "the Ray address must be 'auto', 'local' or a cluster address"),
]


def _main_exit_code(argv: list[str]) -> int:
    """evaluate.main in this process (argparse's errors exit through SystemExit)."""
    import evaluate

    try:
        return evaluate.main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


@pytest.mark.parametrize(("args", "message"), BAD)
def test_bad_robustness_input_exits_2_without_output(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    assert _main_exit_code(["--agents", "VC", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], err
    assert not out.exists()


def test_bad_robustness_input_exits_2_from_the_command_line(tmp_path):
    out = tmp_path / "never"
    proc = run_evaluate("--agents", "VC", "--perturbation", "stormy", "--out", str(out), timeout=120)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "unknown perturbation" in proc.stderr
    assert not out.exists()


def test_ray_address_without_ray_names_the_extra(tmp_path):
    out = tmp_path / "never"
    code = (
        "import sys, runpy; sys.modules['ray'] = None; "  # Ray hidden: find_spec and import fail
        f"sys.argv = ['evaluate.py', '--agents', 'VC', '--ray-address', 'auto', '--out', {str(out)!r}]; "
        "runpy.run_path('evaluate.py', run_name='__main__')"
    )
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        "evaluate.py: error: --ray-address needs Ray, which is not installed; "
        "install it with pip install 'omr-gym[cluster]'"
    )
    assert not out.exists()


def test_run_grid_on_ray_without_ray_raises_the_extra(monkeypatch):
    from harness.ray_backend import RayUnavailableError

    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(RayUnavailableError, match=r"omr-gym\[cluster\]"):
        run_grid(abs, [1], ray_address="auto", progress=False)


# --------------------------------------------------------------------------- Ray against the pool
def _small_grid() -> list[Task]:
    config = build_config(agents=["VC", "FS"], seeds=2, episode_seconds=2)
    cells = [replace(config, perturbation="realistic"), replace(config, perturbation="harsh", perturbation_scale=0.5)]
    return [Task(spec, cfg, seed, False) for cfg in cells for spec in config.agents for seed in (0, 1)]


@pytest.fixture(scope="module")
def local_ray():
    """A Ray instance of 2 CPUs on the loopback interface, shut down afterwards (also on failure)."""
    if not HAS_RAY:
        pytest.skip("ray is not installed (the [cluster] extra)")
    from harness.ray_backend import import_ray, runtime_env

    ray = import_ray(loopback=True)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, runtime_env=runtime_env())
    try:
        yield ray
    finally:
        ray.shutdown()


@pytest.mark.slow  # starting Ray: about 10 s
@pytest.mark.timeout(180)
def test_ray_gives_the_process_pools_results(local_ray):
    from harness.grid import _run_task

    tasks = _small_grid()
    pool = run_grid(_run_task, tasks, workers=2, progress=False)
    on_ray = run_grid(_run_task, tasks, workers=2, progress=False, ray_address="auto")
    assert [r.metrics for r in on_ray] == [r.metrics for r in pool]  # exactly, task by task
    assert [r.end_reason for r in on_ray] == [r.end_reason for r in pool]
    assert len({r.metrics["episode_cost"] for r in pool}) == len(pool)  # the tasks do differ
    assert local_ray.is_initialized()  # a connection it did not make is left open


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_failing_task_on_ray_fails_like_in_the_pool(local_ray):
    from harness.grid import _run_task

    good = _small_grid()
    bad = Task(AgentSpec("BROKEN", "mpc", "clip"), good[0].config, 0, False)  # an MPC without a horizon
    tasks = [good[0], bad, *good[1:]]
    with pytest.raises(RolloutError) as pool_error:
        run_grid(_run_task, tasks, workers=2, progress=False, label=lambda t: t.label)
    t0 = time.monotonic()
    with pytest.raises(RolloutError) as ray_error:
        run_grid(_run_task, tasks, workers=2, progress=False, label=lambda t: t.label, ray_address="auto")
    assert time.monotonic() - t0 < 60
    assert str(ray_error.value) == str(pool_error.value)
    assert str(ray_error.value).startswith("rollout BROKEN seed 0 failed: ValueError: make_agent cannot build")


@pytest.mark.slow  # a Ray instance and an MPC grid interrupted by SIGINT
@pytest.mark.timeout(240)
@pytest.mark.skipif(not (HAS_RAY and HAS_MPC), reason="needs ray (the [cluster] extra) and agents.mpc")
def test_ctrl_c_on_ray_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text('{"earlier": true}\n')
    env = {**os.environ, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    proc = subprocess.Popen(
        [
            sys.executable, str(SCRIPT), "--ray-address", "local", "--workers", "2", "--seeds", "200",
            "--agents", "MPC15,MPC3", "--no-plots", "--out", str(out),
        ],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    time.sleep(20.0)  # Ray is up and the MPC episodes are running by now (400 of them: minutes of work)
    assert proc.poll() is None, proc.communicate()
    t0 = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert time.monotonic() - t0 < 30
    assert proc.returncode == 130, err
    assert messages(err) == ["evaluate.py: interrupted; nothing written"]
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]
    assert (out / "results.json").read_text() == '{"earlier": true}\n'


def test_ray_cluster_not_running_is_exit_1(tmp_path):
    if not HAS_RAY:
        pytest.skip("ray is not installed (the [cluster] extra)")
    out = tmp_path / "never"
    with socket.socket() as probe:  # a loopback port nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {**os.environ, "RAY_ADDRESS": "", "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--agents", "VC", "--episode-seconds", "1", "--ray-address",
         f"127.0.0.1:{port}", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120, env={**env, "TMPDIR": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"evaluate.py: error: cannot start or reach Ray at '127.0.0.1:{port}'"), last
    assert "nothing accepts connections" in last and "nothing written" in last
    assert not out.exists()


@pytest.mark.slow  # a private Ray instance: about 10 s
@pytest.mark.timeout(240)
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (the [cluster] extra)")
def test_cli_table1_on_a_local_ray_instance_matches_the_pool(tmp_path):
    args = ["--agents", "VC,FS", "--seeds", "2", "--episode-seconds", "1", "--no-plots", "--workers", "2"]
    pool = run_evaluate(*args, "--out", str(tmp_path / "pool"))
    on_ray = run_evaluate(*args, "--ray-address", "local", "--out", str(tmp_path / "ray"))
    assert pool.returncode == 0 and on_ray.returncode == 0, pool.stderr + on_ray.stderr
    a, b = (json.loads((tmp_path / d / "results.json").read_text())["agents"] for d in ("pool", "ray"))
    assert a == b


@pytest.mark.slow  # a private Ray instance: about 8 s
@pytest.mark.timeout(240)
@pytest.mark.skipif(not HAS_RAY, reason="ray is not installed (the [cluster] extra)")
def test_a_failing_rollout_on_ray_exits_1_with_one_line(tmp_path):
    # A controller that passes the one-step check before the grid and fails in it, imported by the Ray workers.
    (tmp_path / "flaky_agents.py").write_text(
        "class Flaky:\n"
        "    steps = 0\n"
        "    def reset(self):\n        self.steps = 0\n"
        "    def act(self, obs, info):\n"
        "        self.steps += 1\n"
        "        if self.steps > 5:\n            raise RuntimeError('flaky controller gave up')\n"
        "        return 0.2\n"
    )
    proc = run_evaluate(
        "--agent", "flaky_agents:Flaky", "--agents", "VC", "--seeds", "4", "--episode-seconds", "1",
        "--ray-address", "local", "--workers", "2", "--no-plots", "--out", str(tmp_path / "out"),
        env={"PYTHONPATH": str(tmp_path)},
    )  # fmt: skip
    assert proc.returncode == 1, proc.stderr
    lines = messages(proc.stderr)
    assert len(lines) == 1 and lines[0].startswith("evaluate.py: error: rollout Flaky on eight "), proc.stderr
    assert "RuntimeError: flaky controller gave up" in lines[0] and lines[0].endswith("; nothing written")
    assert not (tmp_path / "out").exists()
