"""Every command-line script answers ``--help``.

argparse formats a help text only when asked, so a ``%`` in an option's help (``95 % CIs``)
passes every other test and crashes ``--help`` with a ValueError. One subprocess runs each
script's ``--help`` through runpy (the imports are paid once) and reports its exit code and
whether a usage line came out.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cli_signals import HAS_PROC, _stat

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted(
    [ROOT / "train.py", ROOT / "evaluate.py", ROOT / "tests" / "step_trace.py", *(ROOT / "benchmarks").glob("*.py")]
)

DRIVER = r"""
import contextlib, io, json, runpy, sys
report = {}
for path in sys.argv[1:]:
    out, err = io.StringIO(), io.StringIO()
    sys.argv = [path, "--help"]
    code = None
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            runpy.run_path(path, run_name="__main__")
    except SystemExit as stop:
        code = stop.code
    except Exception as error:  # the defect this test is for
        code = f"{type(error).__name__}: {error}"
    report[path] = [code, "usage:" in out.getvalue()]
print(json.dumps(report))
"""


def drive(driver: str, *args: str) -> dict:
    """Run a driver in one subprocess (the imports paid once) and return the JSON report it prints last."""
    proc = subprocess.run(
        [sys.executable, "-c", driver, *args], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_every_script_answers_help():
    assert len(SCRIPTS) >= 10, SCRIPTS
    report = drive(DRIVER, *map(str, SCRIPTS))
    failed = {Path(p).relative_to(ROOT).as_posix(): r for p, r in report.items() if r != [0, True]}
    assert not failed, failed


#: One bad value per benchmark script: each must be refused by the parser (one line, exit 2)
#: before any work, not crash later with a traceback (``--steps 0``: a ZeroDivisionError,
#: ``--jobs 0``: the process pool's ValueError) nor run on it (``--radius -1``).
BAD_OPTIONS = {
    "action_scale.py": ["--seeds", "0"],
    "baselines.py": ["--points", "0"],
    "env_step.py": ["--steps", "0"],
    "eval_episode.py": ["--episode-seconds", "nan"],
    "flat_step.py": ["--check-steps", "0"],
    "mpc_hard_starts.py": ["--jobs", "0"],
    "mpc_plant.py": ["--seeds", "5:2"],
    "mpc_solve.py": ["--horizons", "0"],
    "policy_inference.py": ["--model", "README.md"],
    "random_curves.py": ["--seeds", "0"],
    "ranges.py": ["--seed", "-1"],
    "rliable_report.py": ["--results", "README.md", "--reps", "0"],
    "robust_policy.py": ["--scale", "-1"],
    "soak.py": ["--batch", "0"],
    "step_bytecodes.py": ["--top", "0"],
    "step_instructions.py": ["--steps", "0"],
    "vec_baseline.py": ["--num-envs", "0"],
    "vector_env.py": ["--repeats", "inf"],
}

BAD_DRIVER = r"""
import contextlib, io, json, runpy, sys
cases = json.loads(sys.argv[1])
report = {}
for path, argv in cases.items():
    err = io.StringIO()
    sys.argv = [path, *argv]
    code = None
    try:
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
            runpy.run_path(path, run_name="__main__")
    except SystemExit as stop:
        code = stop.code
    except Exception as error:
        code = f"{type(error).__name__}: {error}"
    report[path] = [code, err.getvalue().strip().splitlines()]
print(json.dumps(report))
"""


def test_every_benchmark_refuses_a_bad_number_with_one_line_and_exit_2():
    assert set(BAD_OPTIONS) <= {p.name for p in (ROOT / "benchmarks").glob("*.py")}
    cases = {str(ROOT / "benchmarks" / name): argv for name, argv in BAD_OPTIONS.items()}
    report = drive(BAD_DRIVER, json.dumps(cases))
    failed = {Path(p).name: r for p, r in report.items() if r[0] != 2 or len(r[1]) != 1 or "error:" not in r[1][0]}
    assert not failed, failed


ORPHAN_DRIVER = r"""
import multiprocessing as mp, os, signal, sys
sys.path.insert(0, sys.argv[1])
import robust_policy
pool = mp.get_context("spawn").Pool(2, initializer=robust_policy._worker_init, initargs=(os.getpid(),))
pool.map(abs, [1, 2])  # both workers have run the initializer
print(" ".join(str(p.pid) for p in pool._pool), flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.skipif(not HAS_PROC, reason="needs /proc")
def test_robust_policys_workers_end_with_a_killed_parent():
    # The episode pool's workers outlived a killed (SIGKILL) robust_policy.py, idle forever.
    proc = subprocess.run(
        [sys.executable, "-c", ORPHAN_DRIVER, str(ROOT / "benchmarks")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr[-2000:]
    workers = [int(p) for p in proc.stdout.split()]
    assert len(workers) == 2
    deadline = time.monotonic() + 60  # the parent-death signal is immediate; the margin is for a loaded machine
    while any(_stat(p) is not None for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert all(_stat(p) is None for p in workers), [_stat(p) for p in workers]
