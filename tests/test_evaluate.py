"""evaluate.py end to end, its input validation, interrupts and failures, its output folder,
Table 1 assembly and the metrics."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_signals import (
    HAS_PROC,
    check_stopped,
    evaluate_run,
    messages,
    reason,
    run_evaluate,
    untouched,
    wait_for_moment,
)

from harness.catalogue import AgentSpec
from harness.files import OutputDir, OutputDirError, check_output_dir
from harness.grid import EpisodeResult, RolloutError, aggregate, run_episode, run_grid
from harness.report import ENTRY_KEYS, METRICS, format_table1
from harness.settings import EvalConfig, EvaluationError, build_config
from omr_gym.metrics import EpisodeRecorder, compute_metrics
from omr_gym.robot import RobotParams

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "evaluate.py"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
HAS_MPC = importlib.util.find_spec("agents.mpc") is not None
needs_signals = pytest.mark.skipif(not (HAS_PROC and os.name == "posix"), reason="needs /proc and POSIX signals")


def test_cli_runs_this_checkout():
    proc = subprocess.run(
        [sys.executable, "-c", "import harness.grid, omr_gym; print(harness.grid.__file__)"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert Path(proc.stdout.strip()).resolve().is_relative_to(ROOT.resolve()), proc.stdout + proc.stderr


def run_id_of(out: Path) -> tuple[str, str]:
    """(results.json's run id, table1.md's)."""
    doc = json.loads((out / "results.json").read_text())
    match = re.search(r"^Run: `([^`]+)`", (out / "table1.md").read_text(), re.MULTILINE)
    return doc["run_id"], match.group(1) if match else ""


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "out"
    proc = run_evaluate("--agents", "NC,VC,TP50", "--episode-seconds", "3", "--out", str(out))
    return proc, out


# --------------------------------------------------------------------------- end to end
def test_cli_writes_json_table_and_figures(short_run):
    proc, out = short_run
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["scenario"] == "paper"
    assert list(doc["agents"]) == ["NC", "VC", "TP50"]
    for name, entry in doc["agents"].items():
        missing = set(ENTRY_KEYS) - set(entry)
        assert not missing, f"{name} lacks {missing}"
        assert all(isinstance(entry[k], (int, float)) for k in ENTRY_KEYS)
        assert entry["steps"] == 60  # 3 s at 0.05 s
    assert doc["agents"]["NC"]["max_wheel_speed"] > 0.3  # the unconstrained start exceeds q_max
    for name in ("VC", "TP50"):
        assert doc["agents"][name]["max_wheel_speed"] <= 0.3 + 1e-12

    table = (out / "table1.md").read_text()
    assert "| Performance index | NC | VC | TP50 |" in table
    assert table.count("\n| ") >= 1 + 7  # header and Table 1's seven rows
    assert "Not the paper's setup" in table  # 3 s episodes are not comparable with Table 1
    assert "| Performance index |" in proc.stdout  # the table is printed too

    for name in ("NC", "VC", "TP50", "comparison"):
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == PNG_MAGIC
    assert not list(out.rglob("*.tmp"))  # atomic writes leave no temporary files


def test_cli_runs_a_torch_policy_in_worker_processes(tmp_path):
    # The parent runs every policy for one check step before the pool starts; a forked
    # worker inherited torch's thread pool locked and hung at its first forward pass (the
    # run never finished), so the workers are spawned.  The timeout only catches the hang.
    out = tmp_path / "ppo"
    proc = run_evaluate(
        "--agents", "VC,PPO", "--seeds", "2", "--episode-seconds", "1", "--no-plots", "--workers", "2",
        "--out", str(out), timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["agents"]["PPO"]["seeds"] == 2


def test_cli_seeds_report_mean_and_std(tmp_path):
    out = tmp_path / "seeds"
    proc = run_evaluate(
        "--agents", "FS", "--seeds", "3", "--episode-seconds", "2", "--no-plots", "--workers", "2", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    entry = doc["agents"]["FS"]
    assert doc["scenario"] == "random" and entry["seeds"] == 3
    for key in METRICS:
        assert entry[f"{key}_std"] >= 0.0
    assert entry["mse_position_std"] > 0.0  # different starts, different errors
    assert not (out / "figures").exists()


def test_cli_waypoint_file(tmp_path):
    t = np.linspace(0.0, 2.0 * np.pi, 40, endpoint=False)
    wp = tmp_path / "loop.csv"
    np.savetxt(wp, np.column_stack([1.5 * np.cos(t), np.sin(t)]), delimiter=",")
    out = tmp_path / "wp"
    proc = run_evaluate("--agents", "VS", "--path", str(wp), "--episode-seconds", "2", "--no-plots", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["path"] == str(wp) and doc["scenario"] == "paper-errors"
    assert doc["agents"]["VS"]["travel_distance"] > 0.0


def test_cli_takes_the_env_s_sized_path_specs(tmp_path):
    out = tmp_path / "circle"
    proc = run_evaluate(
        "--agents", "VC", "--path", "circle:0.8", "--episode-seconds", "2", "--no-plots", "--out", str(out)
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads((out / "results.json").read_text())
    assert doc["path"] == "circle:0.8" and doc["scenario"] == "paper-errors"
    assert doc["agents"]["VC"]["travel_distance"] > 0.0


def _write(tmp_path: Path, name: str, text: str) -> str:
    f = tmp_path / name
    f.write_text(text)
    return str(f)


BAD_INPUTS = [
    (["--agents", "NC,XYZ"], "unknown agent 'XYZ'; valid choices: NC, VC, VS"),
    (["--agents", ","], "no agents given; valid choices"),
    (["--path", "eigth"], "unknown path 'eigth'; valid choices: eight, circle, line, random, circle:<radius m>"),
    (["--path", "circle:-1"], "the size in path 'circle:-1' must be a positive number of metres"),
    (["--path", "missing.csv"], "does not exist; valid paths: eight"),
    (["--path", "{tmp}/bad.csv"], "malformed waypoint file"),
    (["--path", "{tmp}/three.txt"], "malformed waypoint file"),
    (["--episode-seconds", "-1"], "episode seconds must be a positive number"),
    (["--episode-seconds", "nan"], "episode seconds must be a positive number"),
    (["--episode-seconds", "inf"], "episode seconds must be a positive number"),
    (["--episode-seconds", "0"], "episode seconds must be a positive number"),
    (["--saturation", "priority:1.5"], "bad saturation 'priority:1.5'; valid choices"),
    (["--saturation", "priority:nan"], "bad saturation 'priority:nan'; valid choices"),
    (["--saturation", "clip:0.5"], "bad saturation 'clip:0.5'; valid choices"),
    (["--seeds", "1.5"], "seeds must be a non-negative integer N (the reset seeds 0..N-1"),
    (["--seeds", "5-2"], "an inclusive range A-B with A <= B, or a list a,b,c of distinct non-negative integers"),
    (["--seeds", "x"], "seeds must be a non-negative integer N (the reset seeds 0..N-1; 0: the paper's start)"),
    (["--seeds", "3,5,3"], "got '3,5,3' (a seed listed twice)"),
    (["--seeds", "3,,5"], "got '3,,5'"),
    (["--workers", "0"], "workers must be a positive integer"),
    (["--workers", "-1"], "workers must be a positive integer"),
    (["--horizon", "0"], "MPC horizons must be positive integers"),
    (["--horizon", "-3"], "MPC horizons must be positive integers"),
    (["--agents", "TP101"], "unknown agent 'TP101'"),
    (["--agents", "MPC0"], "unknown agent 'MPC0'"),
    (["--path", "{tmp}"], "is not a file; valid paths: eight"),
    (["--saturation", "hard"], "unknown saturation 'hard'; valid choices: none, clip, scale, priority"),
    (["--seeds", "-2"], "seeds must be a non-negative integer"),
    (["--horizon", "3,x"], "--horizon must be comma-separated positive integers"),
    (["--workers", "two"], "argument --workers: invalid int value"),
    (["--agents", "PPO", "--models", "{tmp}/no-models"], "PPO unavailable"),
]


@pytest.mark.parametrize(("args", "message"), BAD_INPUTS)
def test_bad_input_exits_nonzero_without_output(tmp_path, args, message):
    _write(tmp_path, "bad.csv", "1,2\n3,four\n5,6\n7,8\n")
    _write(tmp_path, "three.txt", "1 2 3\n4 5 6\n7 8 9\n1 1 1\n")
    out = tmp_path / "never"
    args = [a.format(tmp=tmp_path) for a in args]
    if "--agents" not in args:
        args += ["--agents", "NC"]
    proc = run_evaluate(*args, "--out", str(out))
    assert proc.returncode == 2
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("", "--out must name a folder, got an empty string"),
        ("{tmp}/a-file", "--out '{tmp}/a-file' is an existing file, not a folder"),
        ("{tmp}/a-file/sub", "lies below '{tmp}/a-file', which is an existing file"),
    ],
)
def test_bad_out_exits_2_before_any_rollout(tmp_path, value, message):
    (tmp_path / "a-file").write_text("keep me\n")
    t0 = time.monotonic()
    # MPC15 over 20 seeds would take minutes: the refusal comes before any rollout.
    proc = run_evaluate("--agents", "NC", "--seeds", "20", "--out", value.format(tmp=tmp_path), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message.format(tmp=tmp_path) in lines[0], proc.stderr
    assert time.monotonic() - t0 < 30
    assert (tmp_path / "a-file").read_text() == "keep me\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]  # nothing written to the cwd


def test_unwritable_out_is_refused_before_any_rollout(tmp_path):
    ro = Path("/sys/omr-gym-out")  # sysfs refuses new files even to root, unlike chmod
    if not Path("/sys").is_dir() or _can_create(Path("/sys")):
        pytest.skip("no read-only folder to test with")
    with pytest.raises(OutputDirError, match="is not writable"):
        check_output_dir(ro)
    proc = run_evaluate("--agents", "NC", "--out", str(ro))
    assert proc.returncode == 2 and "is not writable" in proc.stderr and proc.stderr.count("\n") == 1


def _can_create(folder: Path) -> bool:
    try:
        (folder / ".omr-gym-probe").touch()
    except OSError:
        return False
    (folder / ".omr-gym-probe").unlink()
    return True


@pytest.mark.parametrize(
    "kwargs",
    [
        {"seeds": True},
        {"seeds": -1},
        {"seeds": 1.5},
        {"seeds": math.nan},
        {"workers": True},
        {"workers": 0},
        {"workers": 2.0},
        {"episode_seconds": True},
        {"episode_seconds": math.nan},
        {"episode_seconds": -3.0},
        {"episode_seconds": "60"},
        {"horizons": [True]},
        {"horizons": [0]},
        {"horizons": [2.5]},
    ],
)
def test_build_config_refuses_booleans_nan_and_negatives(kwargs):
    with pytest.raises(EvaluationError) as info:
        build_config(agents=["NC"], **kwargs)
    assert "\n" not in str(info.value) and "must be" in str(info.value)


# --------------------------------------------------------------------------- interrupts, failures
def _sleep_or_fail(seconds: float) -> float:
    """A grid task: negative seconds raise at once, others sleep."""
    if seconds < 0:
        raise ValueError("boom\nsecond line")
    time.sleep(seconds)
    return seconds


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failing_task_stops_the_grid_at_once(workers):
    tasks = [30.0, -1.0, 30.0, 30.0] if workers > 1 else [-1.0, 30.0]
    t0 = time.monotonic()
    with pytest.raises(RolloutError, match=r"^rollout -1.0 failed: ValueError: boom second line$"):
        run_grid(_sleep_or_fail, tasks, workers=workers, progress=False)
    assert time.monotonic() - t0 < 10  # not the 30 s of the running task, nor the queue's


def test_progress_bar_counts_parallel_rollouts(capsys):
    assert run_grid(_sleep_or_fail, [0.0, 0.1, 0.0], workers=2, progress=True) == [0.0, 0.1, 0.0]
    assert "3/3" in capsys.readouterr().err


@needs_signals
@pytest.mark.skipif(not HAS_MPC, reason="agents.mpc is not installed")
@pytest.mark.timeout(180)
@pytest.mark.parametrize(
    ("moment", "signum", "group", "workers"),
    [
        ("imports", signal.SIGINT, True, 1),
        ("imports", signal.SIGTERM, False, 1),
        ("compile", signal.SIGINT, False, 1),  # once lost: system() ignored SIGINT while gcc ran
        ("compile", signal.SIGINT, True, 1),  # once a fallback: CasADi took the killed gcc for a missing one
        ("compile", signal.SIGTERM, False, 1),
        pytest.param("compile", signal.SIGINT, False, 2, marks=pytest.mark.slow),
        pytest.param("compile", signal.SIGTERM, True, 2, marks=pytest.mark.slow),
        pytest.param("rollouts", signal.SIGINT, True, 1, marks=pytest.mark.slow),
        pytest.param("rollouts", signal.SIGTERM, False, 2, marks=pytest.mark.slow),  # once orphaned the workers
    ],
    ids=lambda v: ("group" if v else "parent") if isinstance(v, bool) else getattr(v, "name", f"{v}"),
)
def test_evaluate_stops_at_once_with_its_workers_and_compilers(tmp_path, moment, signum, group, workers):
    run, out = evaluate_run(tmp_path, workers, seeds=6 if workers > 1 else 3)
    wait_for_moment(run, moment)
    run.signal(signum, group)
    stopped = run.stopped()
    check_stopped(stopped, signum, line=None)
    (line,) = messages(stopped.stderr)
    # During the imports the stop lands before the run, which says what it wrote.
    expected = f"evaluate.py: {reason(signum)}"
    assert line in (expected, f"{expected}; nothing written"), stopped.describe()
    if moment != "imports":
        assert line == f"{expected}; nothing written"
    untouched(out)


@needs_signals
@pytest.mark.skipif(not HAS_MPC, reason="agents.mpc is not installed")
@pytest.mark.slow  # two workers compiling the MPC
@pytest.mark.timeout(180)
def test_a_second_ctrl_c_changes_neither_the_status_nor_the_message(tmp_path):
    run, out = evaluate_run(tmp_path, workers=2, seeds=6)
    wait_for_moment(run, "compile")
    run.signal(signal.SIGINT, group=True)
    time.sleep(0.05)  # the first one's clean-up is running
    try:
        run.signal(signal.SIGINT, group=True)
    except ProcessLookupError:  # already gone: nothing to absorb
        pass
    stopped = run.stopped()
    check_stopped(stopped, signal.SIGINT, "evaluate.py: interrupted; nothing written")
    assert len(messages(stopped.stderr)) == 1, stopped.describe()
    untouched(out)


FLAKY = """
class Flaky:
    \"\"\"u_ref for five steps, then an exception: it passes the one-step check and fails in the grid.\"\"\"

    def __init__(self):
        self.steps = 0

    def reset(self):
        self.steps = 0

    def act(self, obs, info):
        self.steps += 1
        if self.steps > 5:
            raise RuntimeError("flaky controller gave up")
        return 0.2
"""


@pytest.mark.skipif(not HAS_MPC, reason="agents.mpc is not installed")
def test_a_failing_rollout_stops_the_others_with_one_line(tmp_path):
    (tmp_path / "flaky_agents.py").write_text(FLAKY)
    t0 = time.monotonic()
    proc = run_evaluate(
        "--agent",
        "flaky_agents:Flaky",  # scored beside MPC15, the reference: its 20 episodes queued after Flaky's
        "--workers",
        "2",
        "--seeds",
        "20",
        "--out",
        str(tmp_path / "out"),
        env={"PYTHONPATH": str(tmp_path)},
    )
    assert time.monotonic() - t0 < 60  # the 20 MPC15 episodes alone take longer
    assert proc.returncode == 1, proc.stderr
    lines = messages(proc.stderr)
    assert len(lines) == 1 and re.fullmatch(
        r"evaluate.py: error: rollout Flaky on eight \(nominal\) seed \d+ failed: "
        r"RuntimeError: flaky controller gave up; nothing written",
        lines[0],
    ), proc.stderr
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- output folder
@pytest.mark.slow  # three runs with figures: about 14 s
def test_stale_figures_are_removed_and_files_share_the_run_id(tmp_path):
    out = tmp_path / "out"
    assert run_evaluate("--agents", "NC,VC", "--episode-seconds", "1", "--out", str(out)).returncode == 0
    first = run_id_of(out)
    assert first[0] and first[0] == first[1]
    assert sorted(p.name for p in (out / "figures").iterdir()) == ["NC.png", "VC.png", "comparison.png"]
    (out / "notes.txt").write_text("mine\n")  # not a file evaluate.py writes: left alone

    assert run_evaluate("--agents", "NC", "--episode-seconds", "1", "--out", str(out)).returncode == 0
    second = run_id_of(out)
    assert second[0] == second[1] != first[0]
    assert sorted(p.name for p in (out / "figures").iterdir()) == ["NC.png", "comparison.png"]
    assert json.loads((out / "results.json").read_text())["figures"] == ["figures/NC.png", "figures/comparison.png"]

    assert run_evaluate("--agents", "NC", "--episode-seconds", "1", "--no-plots", "--out", str(out)).returncode == 0
    assert not list((out / "figures").iterdir())  # figures of another run are not left beside this one
    assert (out / "notes.txt").read_text() == "mine\n"
    assert sorted(p.name for p in out.iterdir()) == ["figures", "notes.txt", "results.json", "table1.md"]


def test_two_runs_on_one_out_leave_one_runs_files(tmp_path):
    out = tmp_path / "out"
    runs = [
        subprocess.Popen(
            [sys.executable, str(SCRIPT), "--agents", agent, "--episode-seconds", "1", "--no-plots", "--out", str(out)],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for agent in ("NC", "VC", "VS")
    ]
    for proc in runs:
        _, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
    run_id, table_id = run_id_of(out)
    assert run_id == table_id
    doc = json.loads((out / "results.json").read_text())
    assert f"| Performance index | {next(iter(doc['agents']))} |" in (out / "table1.md").read_text()
    assert sorted(p.name for p in out.iterdir()) == ["results.json", "table1.md"]  # no temporary left


def test_publish_swaps_in_every_file_of_a_run(tmp_path):
    out = OutputDir.check(tmp_path / "new" / "out")
    assert not (tmp_path / "new").exists()  # checking creates nothing
    assert OutputDir.check(out) is out  # a checked folder is not checked again
    out.publish({"a.txt": b"1", "figures/x.png": b"2", "figures/y.png": b"3"}, owned=["figures/*.png"])
    written = out.publish({"a.txt": b"4", "figures/y.png": b"5"}, owned=["figures/*.png"])
    assert written == [out.path / "a.txt", out.path / "figures" / "y.png"]
    assert sorted(p.relative_to(out.path).as_posix() for p in out.path.rglob("*")) == [
        "a.txt",
        "figures",
        "figures/y.png",
    ]
    assert (out.path / "a.txt").read_bytes() == b"4"


def test_out_empty_string_is_refused_in_the_library():
    with pytest.raises(OutputDirError, match="empty string"):
        check_output_dir("")


# --------------------------------------------------------------------------- library
#: Table 1 of the paper as printed there (rows: MSE / ISE position, MSE / ISE orientation,
#: MSE / ISE velocity, travel distance), copied independently of harness.report.
PUBLISHED = {
    "NC": ("0.0156", "18.78", "0.0027", "3.25", "0.0000", "0.00", "11.3149"),
    "VC": ("0.0303", "36.43", "0.0045", "5.43", "0.0011", "1.30", "9.8454"),
    "VS": ("0.0323", "38.80", "0.0085", "10.17", "0.0011", "1.28", "9.7198"),
    "TP25": ("0.0340", "40.81", "0.0027", "3.29", "0.0014", "1.66", "9.6587"),
    "TP50": ("0.0338", "40.57", "0.0029", "3.51", "0.0014", "1.63", "9.6614"),
    "MPC3": ("0.0131", "15.74", "0.0033", "3.99", "0.0015", "1.77", "9.7498"),
    "MPC15": ("0.0131", "15.74", "0.0033", "3.99", "0.0014", "1.73", "9.8415"),
}
_CELL = re.compile(r"^(?P<ours>[-+0-9.e]+) \((?P<paper>[0-9.]+), (?P<rel>[-+][0-9.]+ %|n/a)\)$")


def test_printed_table_shows_the_published_value_beside_ours_in_every_cell():
    """The paper's setup (figure-eight, 60 s) with the constant-speed columns: every Table 1
    cell prints the published number and our relative difference to it."""
    names = ["NC", "VC", "VS", "TP25", "TP50"]
    config = build_config(agents=names)
    run = {n: run_episode(config.spec(n), config, keep_trace=False) for n in names}
    table = format_table1({n: aggregate([ep]) for n, ep in run.items()}, config)
    rows = [ln for ln in table.splitlines() if ln.startswith("| ")][1:8]
    assert len(rows) == 7
    for i, (key, row) in enumerate(zip(METRICS, rows, strict=True)):
        cells = [c.strip() for c in row.strip("|").split("|")][1:]
        for name, cell in zip(names, cells, strict=True):
            m = _CELL.match(cell)
            assert m, f"{name} {key}: {cell!r}"
            assert m["paper"] == PUBLISHED[name][i], f"{name} {key}: {cell!r}"
            paper, ours = float(PUBLISHED[name][i]), run[name].metrics[key]
            if paper:
                assert m["rel"] == f"{100 * (ours - paper) / paper:+.1f} %", cell
            else:
                assert m["rel"] == "n/a"


def test_format_table1_shows_paper_value_and_relative_difference():
    config = build_config(agents=["NC", "FS"])
    entries = {"NC": dict.fromkeys(ENTRY_KEYS, 1.0), "FS": dict.fromkeys(ENTRY_KEYS, 2.0)}
    entries["NC"]["mse_position"] = 0.0156 * 1.1
    table = format_table1(entries, config)
    row = next(ln for ln in table.splitlines() if ln.startswith("| MSE position"))
    assert "0.0172 (0.0156, +10.0 %)" in row
    assert row.rstrip().endswith("| 2.0000 |")  # FS has no paper column
    vel = next(ln for ln in table.splitlines() if ln.startswith("| MSE velocity"))
    assert "(0.0000, n/a)" in vel  # the paper's 0 has no relative difference


def _episode(value: float, end: str | None = None) -> EpisodeResult:
    return EpisodeResult({"mse_position": value}, {}, end, RobotParams(), 0.2)


def test_aggregate_means_and_sample_std():
    entry = aggregate([_episode(v) for v in (1.0, 2.0, 3.0)])
    assert entry["mse_position"] == pytest.approx(2.0)
    assert entry["mse_position_std"] == pytest.approx(1.0)
    assert entry["seeds"] == 3
    assert "terminated_episodes" not in entry
    entry = aggregate([_episode(1.0, "off path"), _episode(2.0), _episode(3.0, "off path")])
    assert entry["terminated_episodes"] == 2 and entry["termination"] == ["off path"]


def test_nc_reproduces_table1_within_one_percent():
    config = EvalConfig(agents=(AgentSpec("NC", "constant", "none"),))
    m = run_episode(config.agents[0], config, keep_trace=False).metrics
    assert m["steps"] == 1200
    for key in ("mse_position", "ise_position", "mse_orientation", "ise_orientation", "travel_distance"):
        published = float(PUBLISHED["NC"][METRICS.index(key)])
        np.testing.assert_allclose(m[key], published, rtol=0.01, err_msg=key)
    assert m["mse_velocity"] < 1e-12  # NC moves at exactly u_ref


@pytest.mark.skipif(not HAS_MPC, reason="agents.mpc is not installed")
def test_mpc_beats_clamping_and_respects_the_limit():
    config = EvalConfig(
        agents=(
            AgentSpec("NC", "constant", "none"),
            AgentSpec("VC", "constant", "clip"),
            AgentSpec("MPC3", "mpc", "clip", horizon=3),
        )
    )
    m = {s.name: run_episode(s, config, keep_trace=False) for s in config.agents}
    mpc = m["MPC3"].metrics
    assert mpc["max_wheel_speed_commanded"] <= 0.3 + 1e-6
    assert mpc["mse_position"] < m["VC"].metrics["mse_position"]
    assert mpc["mse_position"] < m["NC"].metrics["mse_position"]
    assert {"solve_ms_median", "solve_ms_p99"} <= set(m["MPC3"].stats)


# --------------------------------------------------------------------------- metrics
def test_compute_metrics_against_hand_computed_values():
    errors = np.array([[0.1, 0.2, 0.3], [0.0, 0.1, -0.1], [0.0, 0.0, 0.0]])
    speeds = np.array([0.1, 0.2])
    s = np.array([0.0, 0.5, 1.2])
    applied = np.array([[0.1, -0.3, 0.2], [0.25, 0.0, 0.0]])
    commanded = np.array([[0.1, -0.5, 0.2], [0.25, 0.0, 0.0]])
    m = compute_metrics(errors, speeds, s, 0.2, applied, commanded, np.array([True, False]), np.array([1.0, 2.5]))
    # position: 0.05, 0.01, 0; orientation: 0.09, 0.01, 0; velocity: 0.01, 0
    assert m.mse_position == pytest.approx(0.06 / 3)
    assert m.ise_position == pytest.approx(0.06)
    assert m.mse_orientation == pytest.approx(0.10 / 3)
    assert m.ise_orientation == pytest.approx(0.10)
    assert m.mse_velocity == pytest.approx(0.005)
    assert m.ise_velocity == pytest.approx(0.01)
    assert m.travel_distance == pytest.approx(1.2)
    assert m.max_wheel_speed == pytest.approx(0.3)
    assert m.max_wheel_speed_commanded == pytest.approx(0.5)
    assert m.saturated_steps == 1
    assert m.episode_cost == pytest.approx(3.5)
    assert m.steps == 2
    with pytest.raises(ValueError, match="samples"):
        compute_metrics(errors, speeds, s[:2], 0.2)


def test_recorder_matches_hand_computation_from_info():
    import gymnasium as gym

    env = gym.make("OMRPathFollow-v0", saturation="clip")
    _, info = env.reset(options={"scenario": "paper"})
    rec = EpisodeRecorder(0.2)
    rec.reset(info)
    errs, speeds, rewards = [info["tracking_errors"]], [], []
    for _ in range(30):
        _, r, _, _, info = env.step(0.2)
        rec.step(info["action"], r, info, 0.05)
        errs.append(info["tracking_errors"])
        speeds.append(info["speed"])
        rewards.append(r)
    env.close()
    e = np.array(errs)
    m = rec.metrics()
    assert m.ise_position == pytest.approx(float(np.sum(e[:, 0] ** 2 + e[:, 1] ** 2)))
    assert m.mse_orientation == pytest.approx(float(np.mean(e[:, 2] ** 2)))
    assert m.mse_velocity == pytest.approx(float(np.mean((np.array(speeds) - 0.2) ** 2)))
    assert m.episode_cost == pytest.approx(-sum(rewards))
    assert not math.isclose(m.mse_velocity, 0.0)  # clipping slowed the start
