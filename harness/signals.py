"""Stopping when told: the command lines' signal handling and the lifetime of their workers.

This module imports the standard library only, so that a command line installs its
handling before it imports torch, CasADi or Stable-Baselines3 (:func:`run_cli`).

**The command lines** (``evaluate.py``, ``train.py``; :func:`install`): the first SIGINT or
SIGTERM raises :class:`Interrupted` (a ``KeyboardInterrupt`` that carries the signal) in the
main thread, wherever it is: the code unwinds through its ``finally`` blocks and
``except KeyboardInterrupt`` clauses (pools stopped, temporary folders removed, ``train.py``'s
checkpoint written) and the process exits with 128 + the signal (130 for SIGINT, 143 for
SIGTERM) and one line on stderr.  Later signals are absorbed, so that a second Ctrl-C
neither interrupts that clean-up nor changes the exit status; should the process still be
running :data:`GRACE_SECONDS` after the first signal, a watchdog ends it with the same
status.  :func:`deferred` holds a signal back over a few lines that must run to their end
(the swap of a run's files into its folder).

**Worker processes** (every process pool the project starts; :func:`worker_init` as the
pool's initializer, with the pool started inside :func:`blocked`): Ctrl-C is the parent's
(ignored); each worker leads its own process group; SIGTERM raises :class:`WorkerExit`, a
``SystemExit``, so that the task unwinds (the MPC's compiler is killed, its folder
removed) and the process ends; and each worker dies with its parent, whatever ends the
parent, SIGKILL included: Linux sends it SIGTERM when the parent dies
(``prctl(PR_SET_PDEATHSIG)``), and elsewhere, or when the parent is not the process that
started it, a thread watches the parent.  A worker that finds its parent gone removes the
pool's temporary folder, which the parent can no longer do.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from typing import Any, NoReturn, TypeVar

__all__ = [
    "GRACE_SECONDS",
    "STOP_SIGNALS",
    "Interrupted",
    "WorkerExit",
    "blocked",
    "deferred",
    "die_with_parent",
    "install",
    "install_again",
    "installed",
    "interruption",
    "run_cli",
    "run_in_worker",
    "worker_init",
]

T = TypeVar("T")
R = TypeVar("R")

#: The signals that stop a command line: Ctrl-C and a scheduler's (or ``kill``'s) SIGTERM.
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: Seconds after the first signal before the watchdog ends a process that has not stopped.
GRACE_SECONDS = 10.0
#: Seconds between two looks at the parent, where the parent-death signal is not available.
WATCH_SECONDS = 0.5
#: An orphaned worker's tries at removing the pool's temporary folder, and the pause between them (s).
REMOVE_TRIES = 20
REMOVE_PAUSE = 0.05
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


class Interrupted(KeyboardInterrupt):
    """A stop signal, raised where the main thread was when it arrived.

    A ``KeyboardInterrupt``, so that every ``except KeyboardInterrupt`` (the checkpoint of an
    interrupted training) also handles SIGTERM.

    Args:
        signum: the signal's number.

    Attributes:
        signum: the signal's number.
        note: what was done before the stop took effect (set where a block ran to its end,
            :func:`deferred`); None: nothing.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = int(signum)
        self.note: str | None = None

    @property
    def exit_status(self) -> int:
        """128 + the signal, as a shell reports a process the signal ended (130, 143)."""
        return 128 + self.signum

    @property
    def reason(self) -> str:
        """``"interrupted"`` (SIGINT) or ``"terminated (SIGTERM)"``."""
        if self.signum == signal.SIGINT:
            return "interrupted"
        return f"terminated ({signal.Signals(self.signum).name})"


def interruption(exc: KeyboardInterrupt) -> Interrupted:
    """``exc`` as an :class:`Interrupted`.

    A plain ``KeyboardInterrupt`` (a library may raise its own for the one it caught, as
    Ray does) is the first signal :func:`install`'s handler received, else SIGINT's.
    """
    if isinstance(exc, Interrupted):
        return exc
    return Interrupted(_Main.signum if _Main.signum is not None else signal.SIGINT)


class _Main:
    """The state of the command line's handler (one per process)."""

    signum: int | None = None  # the first stop signal received
    raised = False  # whether it has been raised as Interrupted
    depth = 0  # nesting of deferred() blocks


def _handler(signum: int, frame: Any) -> None:
    if _Main.signum is not None:
        return  # a second signal: the clean-up of the first runs to its end
    _Main.signum = signum
    _start_watchdog(signum)
    if _Main.depth == 0:
        _Main.raised = True
        raise Interrupted(signum)


def _start_watchdog(signum: int) -> None:
    timer = threading.Timer(GRACE_SECONDS, _force_exit, args=(signum,))
    timer.daemon = True
    timer.start()


def _force_exit(signum: int) -> None:
    name = signal.Signals(signum).name
    with contextlib.suppress(Exception):
        sys.stderr.write(f"still running {GRACE_SECONDS:.0f} s after {name}: exiting now\n")
        sys.stderr.flush()
    os._exit(128 + signum)


def install() -> None:
    """Make SIGINT and SIGTERM raise :class:`Interrupted` once, then be absorbed (main thread only)."""
    _Main.signum, _Main.raised, _Main.depth = None, False, 0
    for signum in STOP_SIGNALS:
        signal.signal(signum, _handler)


def installed() -> bool:
    """Whether this process runs :func:`install`'s handler (for code that must put it back)."""
    return signal.getsignal(signal.SIGTERM) is _handler


def install_again() -> None:
    """Put :func:`install`'s handler back, keeping its state, after a library replaced it (Ray's ``init``)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, _handler)


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """A block that a stop signal does not interrupt: it is raised when the block ends.

    Only with :func:`install`'s handler (elsewhere the block runs as it is).  Keep the
    block short: the process stops only after it.
    """
    _Main.depth += 1
    try:
        yield
    finally:
        _Main.depth -= 1
    if _Main.depth == 0 and _Main.signum is not None and not _Main.raised:
        _Main.raised = True
        raise Interrupted(_Main.signum)


@contextlib.contextmanager
def blocked() -> Iterator[None]:
    """SIGINT and SIGTERM blocked in this thread for the block; delivered when it ends.

    Processes started inside inherit the mask: a worker then receives a stop signal only
    after :func:`worker_init` has set it up (a signal cannot catch it half-started).
    """
    if not hasattr(signal, "pthread_sigmask"):  # not POSIX: nothing to block
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def run_cli(prog: str, main: Callable[[], int]) -> NoReturn:
    """Install the handling, run ``main`` and exit with its status (128 + signal when stopped).

    ``main`` prints its own line for a stop it catches (it knows what was written); a stop
    it does not catch (during the imports, say) prints ``<prog>: interrupted``.  After a
    stop the process ends once the exit functions (``atexit``) have run, without the
    interpreter's seconds-long freeing of every module.

    Args:
        prog: the command's name in the message.
        main: the command line; returns the exit status.
    """
    install()
    status: int | str | None
    try:
        status = main()
    except KeyboardInterrupt as exc:
        stop = interruption(exc)
        print(f"{prog}: {stop.reason}", file=sys.stderr)
        status = stop.exit_status
    except SystemExit as exc:  # argparse's --help and its errors
        status = exc.code
    except Exception:
        if _Main.signum is None:
            raise
        # The stop arrived inside C code that turned it into its own error (an extension
        # module's import, e.g. NumPy's, fails with an ImportError when a signal interrupts
        # it): the stop is what happened, so report it as one.
        stop = Interrupted(_Main.signum)
        print(f"{prog}: {stop.reason}", file=sys.stderr)
        status = stop.exit_status
    # Ignored from here on: the interpreter's shutdown puts the default action back on
    # signals that have a Python handler, and a second Ctrl-C would then kill the process.
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    if _Main.signum is None:
        sys.exit(status)
    # Stopped: the run's clean-up is done; the interpreter's own (freeing every module of
    # torch, CasADi and SB3) takes seconds and serves nothing, so exit after the exit
    # functions (atexit: pools, Ray, logging) without it.
    status = 128 + _Main.signum  # a stop that main caught, or one absorbed while it returned
    run_exit_functions = getattr(atexit, "_run_exitfuncs", None)
    if run_exit_functions is not None:
        run_exit_functions()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(status)


# ------------------------------------------------------------------------------ workers
class WorkerExit(SystemExit):
    """SIGTERM in a worker: unwinds the task, then ends the process (status 128 + signal)."""


class _Worker:
    """The state of a worker's handler."""

    parent: int | None = None
    direct = True  # whether the parent is the process that started this one
    tmpdir: str | None = None
    exiting = False
    busy = False  # running a task under run_in_worker


def _alive(pid: int) -> bool:
    """Whether the process ``pid`` runs: not gone, and (where ``/proc`` says) not a zombie.

    A killed process stays a zombie until its own parent reaps it, and a parent that first
    reads the killed one's output to its end (``subprocess.run(..., capture_output=True)``)
    reaps it only once every holder of those pipes has ended: an orphaned worker that waited
    for the zombie to go would keep the pipes, and both would wait forever.
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, someone else's
        pass
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as stat:
            text = stat.read()
    except OSError:  # no /proc (not Linux), or gone meanwhile: kill(0) has answered
        return True
    return text[text.rindex(")") + 2 :][:1] not in ("Z", "X")


def _parent_alive(parent: int, direct: bool) -> bool:
    """Whether ``parent`` runs (``direct``: whether it is still this process's parent)."""
    return os.getppid() == parent if direct else _alive(parent)


def _worker_handler(signum: int, frame: Any) -> None:
    if _Worker.exiting:
        return
    _Worker.exiting = True
    if not _Worker.busy:  # nothing to unwind; a task removes the folder once it has unwound
        _remove_orphaned_tmpdir()
    raise WorkerExit(128 + signum)


def _remove_orphaned_tmpdir() -> None:
    """Remove the pool's temporary folder when the parent, which owns it, is gone.

    The pool's other workers end at the same moment and may still be removing their own
    files in it (a compiler's build folder, which its tied shell also removes), so that one
    pass can find the folder not yet empty: it is tried again for up to a second.
    """
    parent, tmpdir = _Worker.parent, _Worker.tmpdir
    if tmpdir is None or parent is None or _parent_alive(parent, _Worker.direct):
        return
    for _ in range(REMOVE_TRIES):
        shutil.rmtree(tmpdir, ignore_errors=True)
        if not os.path.lexists(tmpdir):
            return
        threading.Event().wait(REMOVE_PAUSE)


def die_with_parent(parent: int, signum: int = signal.SIGTERM) -> None:
    """Have ``signum`` sent to this process when the process ``parent`` ends, however it ends.

    Linux: the parent-death signal (``prctl(PR_SET_PDEATHSIG)``) when ``parent`` is this
    process's parent; otherwise a daemon thread looks every :data:`WATCH_SECONDS`.  A
    parent already gone sends the signal at once.
    """
    direct = os.getppid() == parent
    if direct and sys.platform.startswith("linux") and _set_pdeathsig(signum):
        if os.getppid() != parent:  # it died before the prctl call took effect
            os.kill(os.getpid(), signum)
        return
    threading.Thread(target=_watch_parent, args=(parent, direct, signum), name="watch-parent", daemon=True).start()


def _set_pdeathsig(signum: int) -> bool:
    try:
        import ctypes  # the C library's prctl: Linux only

        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(_PR_SET_PDEATHSIG, int(signum), 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int, direct: bool, signum: int) -> None:
    wake = threading.Event()
    while _parent_alive(parent, direct):
        wake.wait(WATCH_SECONDS)
    os.kill(os.getpid(), signum)


def worker_init(parent: int, tmpdir: str | None = None) -> None:
    """Set a pool's worker up (the pool's ``initializer``; the module docstring).

    Args:
        parent: the process id of the process that owns the pool.
        tmpdir: the worker's temporary folder (``tempfile.tempdir``), owned by the parent;
            the worker removes it if it finds the parent gone.  None: the system's.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    signal.signal(signal.SIGTERM, _worker_handler)
    _Worker.parent, _Worker.direct, _Worker.tmpdir, _Worker.exiting = parent, os.getppid() == parent, tmpdir, False
    if hasattr(os, "setpgrp"):
        os.setpgrp()  # its own process group: the parent ends it and what it started together
    if tmpdir is not None:
        tempfile.tempdir = tmpdir
        # Also at a plain exit: a worker whose parent was killed ends when its task queue
        # closes, and that path runs neither the signal handler nor run_in_worker's cleanup.
        atexit.register(_remove_orphaned_tmpdir)
    die_with_parent(parent)
    if hasattr(signal, "pthread_sigmask"):
        try:  # blocked() by the parent; a signal that came meanwhile is handled here
            signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        except WorkerExit as exc:  # nothing to unwind yet (a pool would log it as a failed start)
            os._exit(_status(exc))


def run_in_worker(fn: Callable[[T], R], arg: T) -> R:
    """``fn(arg)`` in a worker of a ``concurrent.futures`` pool, which a SIGTERM ends.

    The executor catches every exception of a task, ``SystemExit`` included, and would
    keep the process waiting for the next one; this ends it once the task has unwound.
    """
    _Worker.busy = True
    try:
        return fn(arg)
    except WorkerExit as exc:  # unwound: its own files are gone
        _remove_orphaned_tmpdir()
        os._exit(_status(exc))
    finally:
        _Worker.busy = False


def _status(exc: SystemExit) -> int:
    return exc.code if isinstance(exc.code, int) else 1
