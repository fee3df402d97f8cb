"""Every command-line script answers ``--help``.

argparse formats a help text only when asked, so a ``%`` in an option's help (``95 % CIs``)
passes every other test and crashes ``--help`` with a ValueError. One subprocess runs each
script's ``--help`` through runpy (the imports are paid once) and reports its exit code and
whether a usage line came out.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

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


def test_every_script_answers_help():
    assert len(SCRIPTS) >= 10, SCRIPTS
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, *map(str, SCRIPTS)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    failed = {Path(p).relative_to(ROOT).as_posix(): r for p, r in report.items() if r != [0, True]}
    assert not failed, failed
