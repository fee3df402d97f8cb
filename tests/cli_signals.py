"""Start a command line, wait for a moment of its run, signal it, and check how it stopped.

One helper for every signal test (tests/test_signals.py, tests/test_evaluate.py,
tests/test_train.py): :class:`CliRun` starts ``python <script> ...`` in its own process group
with its own ``TMPDIR``, records every process it starts (children of children included,
by PID and start time, read from /proc), and waits for a moment of the run that it
detects rather than guesses (the handler installed, a C compiler running, a line on
stdout); :meth:`CliRun.signal` sends a signal to the process or to its whole group and
:meth:`CliRun.stopped` returns the exit status, the time from the signal to the exit, the
output, the processes still alive and what is left in ``TMPDIR``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROC = Path("/proc")
HAS_PROC = PROC.is_dir() and (PROC / "self" / "stat").is_file()
#: Names (``comm``) of the processes of a C compilation.
COMPILER_NAMES = frozenset({"cc", "gcc", "cc1", "as", "collect2", "ld"})
POLL = 0.02  # s between two looks at /proc


def run_evaluate(
    *args: str, cwd: Path = ROOT, env: dict[str, str] | None = None, timeout: float = 600
) -> subprocess.CompletedProcess:
    """``python evaluate.py <args>`` to its end (``env``: more environment variables)."""
    return subprocess.run(
        [sys.executable, str(ROOT / "evaluate.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


def _stat(pid: int) -> tuple[str, int, int] | None:
    """(comm, parent pid, start time in clock ticks) of a process, None if it is gone."""
    try:
        text = (PROC / str(pid) / "stat").read_text()
    except OSError:
        return None
    comm = text[text.index("(") + 1 : text.rindex(")")]
    fields = text[text.rindex(")") + 2 :].split()
    state, ppid, start = fields[0], int(fields[1]), int(fields[19])
    return None if state in ("Z", "X") else (comm, ppid, start)


def _all() -> dict[int, tuple[str, int, int]]:
    found = {}
    for entry in PROC.iterdir():
        if entry.name.isdigit():
            info = _stat(int(entry.name))
            if info is not None:
                found[int(entry.name)] = info
    return found


def caught_signals(pid: int) -> int:
    """The mask of signals the process has handlers for (``SigCgt`` in /proc/<pid>/status)."""
    for line in (PROC / str(pid) / "status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return int(line.split()[1], 16)
    return 0


@dataclass
class Stopped:
    """How a signalled run ended.

    Attributes:
        returncode: the exit status (negative: killed by that signal).
        seconds: from the signal to the exit of the process (and of everything holding its output).
        stdout: its output.
        stderr: its error output.
        alive: the processes it started that are still running (pid, comm).
        tmp_left: the names left in its TMPDIR.
    """

    returncode: int
    seconds: float
    stdout: str
    stderr: str
    alive: list[tuple[int, str]] = field(default_factory=list)
    tmp_left: list[str] = field(default_factory=list)

    def describe(self) -> str:
        return (
            f"rc {self.returncode} after {self.seconds:.2f} s, alive {self.alive}, tmp {self.tmp_left}\n"
            f"--- stdout\n{self.stdout[-3000:]}\n--- stderr\n{self.stderr[-3000:]}"
        )


class CliRun:
    """``python <script> <args>`` in its own process group, watched (the module docstring).

    Args:
        script: the command line (``evaluate.py``, ``train.py``) in the repository.
        args: its arguments.
        tmp: its TMPDIR (created).
        env: more environment variables.
    """

    def __init__(self, script: str, args: list[str], tmp: Path, env: dict[str, str] | None = None) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        self.tmp = tmp
        self.proc = subprocess.Popen(
            [sys.executable, str(ROOT / script), *args],
            cwd=ROOT,
            env={**os.environ, "TMPDIR": str(tmp), "PYTHONUNBUFFERED": "1", **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        self.pid = self.proc.pid
        self.started = time.monotonic()
        self.sent: float | None = None
        self.descendants: dict[int, tuple[str, int]] = {}  # pid -> (comm, start time)
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._done = threading.Event()
        self._watch = threading.Thread(target=self._track, daemon=True)
        self._watch.start()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    # ---------------------------------------------------------------- watching
    def _track(self) -> None:
        while not self._done.is_set():
            self._scan()
            time.sleep(POLL)

    def _scan(self) -> dict[int, tuple[str, int]]:
        """Record the processes the run started; returns them (pid -> (comm, start time))."""
        procs = _all()
        with self._lock:
            known = {self.pid} | set(self.descendants)
            grew = True
            while grew:
                grew = False
                for pid, (comm, ppid, start) in procs.items():
                    if ppid in known and pid not in known:
                        known.add(pid)
                        self.descendants[pid] = (comm, start)
                        grew = True
                    elif pid in self.descendants and self.descendants[pid][1] == start:
                        self.descendants[pid] = (comm, start)  # the name after exec
            return dict(self.descendants)

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)

    def wait_for(self, condition: Callable[[], bool], what: str, timeout: float = 120.0) -> float:
        """Poll ``condition`` until it holds; returns the seconds since the start."""
        deadline = time.monotonic() + timeout
        while not condition():
            if self.proc.poll() is not None:
                raise AssertionError(f"the run ended (rc {self.proc.returncode}) before {what}:\n{self._output()}")
            if time.monotonic() > deadline:
                self.kill()
                raise AssertionError(f"no {what} within {timeout} s:\n{self._output()}")
            time.sleep(POLL)
        return time.monotonic() - self.started

    def _output(self) -> str:
        self.kill()
        return "".join(self.lines) + (self.proc.stderr.read() if self.proc.stderr else "")

    # ---------------------------------------------------------------- moments
    def handler_installed(self) -> bool:
        """Whether the process handles SIGTERM (harness.signals.install has run)."""
        try:
            return bool(caught_signals(self.pid) & (1 << (signal.SIGTERM - 1)))
        except OSError:
            return False

    def compiling(self) -> bool:
        """Whether a C compiler runs among the processes the run started."""
        return any(comm in COMPILER_NAMES and _alive(pid, start) for pid, (comm, start) in self._scan().items())

    def workers(self) -> list[int]:
        """The Python processes the run started that are alive (its pool's workers)."""
        return [pid for pid, (comm, start) in self._scan().items() if comm.startswith("python") and _alive(pid, start)]

    def alive(self) -> list[tuple[int, str]]:
        """Every process the run started that is still running, (pid, comm): workers by any name (``ray::IDLE``)."""
        return [(pid, comm) for pid, (comm, start) in self._scan().items() if _alive(pid, start)]

    def printed(self, prefix: str) -> bool:
        """Whether a line of its stdout starts with ``prefix``."""
        return any(line.startswith(prefix) for line in self.lines)

    # ---------------------------------------------------------------- stopping
    def signal(self, signum: int, group: bool) -> None:
        """Send ``signum`` to the process, or to its process group (as a terminal's Ctrl-C does)."""
        self._scan()
        self.sent = time.monotonic()
        if group:
            os.killpg(self.pid, signum)
        else:
            os.kill(self.pid, signum)

    def stopped(self, timeout: float = 60.0) -> Stopped:
        """Wait for the end (and for everything holding its output) and report."""
        try:
            self.proc.wait(timeout=timeout)
            self._reader.join(timeout=timeout)  # until nothing holds its stdout any more
            seconds = time.monotonic() - (self.sent if self.sent is not None else self.started)
            stderr = self.proc.stderr.read() if self.proc.stderr else ""
            self._done.set()
            self._watch.join()
            time.sleep(0.2)  # a process signalled at the parent's exit needs a moment to go
            alive = self.alive()
            tmp_left = sorted(p.name for p in self.tmp.iterdir())
        finally:
            self.kill()  # whatever is left, after it has been counted
        return Stopped(self.proc.returncode, seconds, "".join(self.lines), stderr, alive, tmp_left)

    def kill(self) -> None:
        """Kill the run and everything it started (the test's own clean-up)."""
        for pid, (_, start) in self._scan().items():
            if _alive(pid, start):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def _alive(pid: int, start: int) -> bool:
    info = _stat(pid)
    return info is not None and info[2] == start


#: What a run may leave in its TMPDIR that is not the project's: torch's compile cache and
#: Ray's session logs (kept by Ray after every run, interrupted or not).
FOREIGN_TMP = ("torchinductor_", "ray")


def check_stopped(stopped: Stopped, signum: int, line: str | None, within: float = 3.0) -> None:
    """The checks of every signal test.

    Exit status 128 + signal; stopped within ``within`` seconds of the signal; stderr's
    last line is ``line`` (None: not checked) and holds no traceback; no process the run
    started is alive; nothing of the project's left in TMPDIR.
    """
    info = stopped.describe()
    assert stopped.returncode == 128 + signum, info
    assert stopped.seconds <= within, info
    assert "Traceback" not in stopped.stderr and "KeyboardInterrupt" not in stopped.stderr, info
    if line is not None:
        assert stopped.stderr.strip().splitlines()[-1:] == [line], info
    assert stopped.alive == [], info
    assert [n for n in stopped.tmp_left if not n.startswith(FOREIGN_TMP)] == [], info


# ------------------------------------------------------------------------------ evaluate.py
EARLIER = '{"earlier": true}\n'
#: An evaluation of a few seconds whose first MPC15 episode compiles the model.
GRID = ["--agents", "MPC15,FS,VC", "--no-plots"]


def evaluate_run(tmp_path: Path, workers: int, seeds: int, env: dict[str, str] | None = None) -> tuple[CliRun, Path]:
    """``evaluate.py`` on :data:`GRID` into ``tmp_path/out``, which holds an earlier run's results.json."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.json").write_text(EARLIER)  # an earlier run's, which a stopped run must leave alone
    args = [*GRID, "--seeds", str(seeds), "--workers", str(workers), "--out", str(out)]
    return CliRun("evaluate.py", args, tmp_path / "tmp", env), out


def wait_for_moment(run: CliRun, moment: str) -> None:
    """``"imports"`` (the handler in place, NumPy, CasADi and torch still loading), ``"compile"``
    (a C compiler running) or ``"rollouts"`` (the first model compiled: episodes running)."""
    if moment == "imports":
        run.wait_for(run.handler_installed, "the signal handler")
    elif moment == "compile":
        run.wait_for(run.compiling, "a C compiler")
    elif moment == "rollouts":
        run.wait_for(run.compiling, "a C compiler")
        run.wait_for(lambda: not run.compiling(), "the end of the first compilation")
    else:
        raise ValueError(f"unknown moment {moment!r}")


def untouched(out: Path) -> None:
    """The output folder holds the earlier run's results.json only, unchanged."""
    assert sorted(p.name for p in out.iterdir()) == ["results.json"]
    assert (out / "results.json").read_text() == EARLIER


#: A plain progress line of a grid (harness.grid.Progress), printed every few seconds off a terminal.
PROGRESS_LINE = re.compile(r"^(guarded )?rollouts \d+/\d+, \d+ s(, ~\d+ s left)?$")


def messages(stderr: str) -> list[str]:
    """The lines of ``stderr`` without the grid's progress lines."""
    return [ln for ln in stderr.strip().splitlines() if not PROGRESS_LINE.match(ln)]


def reason(signum: int) -> str:
    """What the command lines print for a stop signal."""
    return "interrupted" if signum == signal.SIGINT else f"terminated ({signal.Signals(signum).name})"
