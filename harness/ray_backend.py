"""A grid's tasks on a Ray cluster: the same tasks, results and failures as the process pool.

:func:`harness.grid.run_grid` calls :func:`run_on_ray` when given a Ray address
(``evaluate.py --ray-address``); docs/scaling.md says how to start a cluster.  Each task is
one Ray task (one CPU, never retried); the results come back in the order of the tasks,
so a seeded grid gives the numbers of the process pool.  The project's packages
(``omr_gym``, ``agents``, ``harness``) travel with the job (Ray's ``py_modules``,
:func:`runtime_env`), so every worker runs the code this process runs; the third-party
packages must be installed on every node.

Failures behave as in the pool: the first failing task stops the others (the queued and
running tasks are cancelled, their workers ended) and raises one line naming the task;
Ctrl-C or SIGTERM does the same and raises :class:`KeyboardInterrupt`
(:class:`harness.signals.Interrupted`; ``ray.init`` replaces the SIGTERM handler, which is
put back).  A Ray instance this process started (``"local"``) is shut down afterwards, also
when the start itself is interrupted; from a cluster it joined, only this process
disconnects.  The processes of a local instance end with this one even when it is killed
(SIGKILL): Ray's own parent-death signal ends most of them, and a reaper started here
(:func:`_tie_local_instance`) the agents that Ray leaves running for minutes.

A ``"local"`` instance stays on the loopback interface: Ray's own switch
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (set here, unless already set, before Ray is
imported) makes Ray use 127.0.0.1 as the node's address instead of the machine's network
address, which only a cluster of several machines needs.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import agents
import harness
import omr_gym
from agents.tied import TiedProcess, start_tied
from harness import signals

__all__ = ["LOCAL", "ClusterError", "RayUnavailableError", "import_ray", "run_on_ray", "runtime_env"]

T = TypeVar("T")
R = TypeVar("R")
#: The address that starts a private Ray instance on this machine for the run.
LOCAL = "local"
POLL_SECONDS = 0.1  # how often the driver wakes while the tasks run (Ctrl-C lands then)
#: How long to wait for a TCP connection to an explicit head address before giving up.
PROBE_SECONDS = 5.0
#: Seconds cancelled tasks have to unwind before their workers are killed.
CANCEL_SECONDS = 1.0


#: Ray's switch that, off, keeps a single-machine instance on 127.0.0.1.
LOOPBACK_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


class RayUnavailableError(RuntimeError):
    """Ray is not installed; the message names the extra that installs it."""


class ClusterError(RuntimeError):
    """Ray could not be started or the cluster not reached; the message is one line."""


def import_ray(loopback: bool = False) -> Any:
    """The ``ray`` module.

    Args:
        loopback: keep an instance started by this process on 127.0.0.1 (the module
            docstring); effective when Ray is not imported yet.

    Raises:
        RayUnavailableError: Ray is not installed.
    """
    if loopback:
        os.environ.setdefault(LOOPBACK_SWITCH, "0")
    try:
        import ray  # optional: the [cluster] extra
    except ImportError:
        raise RayUnavailableError(
            "running on a Ray cluster needs Ray, which is not installed; install it with pip install 'omr-gym[cluster]'"
        ) from None
    return ray


def runtime_env() -> dict[str, Any]:
    """The job's runtime environment: this process's project code, one thread per task.

    Pass it to ``ray.init`` when starting Ray yourself before :func:`run_on_ray` (which
    uses the connection it finds as it is).
    """
    folders = [os.path.dirname(os.path.abspath(str(m.__file__))) for m in (omr_gym, agents, harness)]
    threads = {name: "1" for name in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}
    return {"py_modules": folders, "env_vars": threads}


def _probe(address: str) -> None:
    """Fail fast when nothing listens at an explicit ``host:port`` (Ray itself retries for minutes).

    ``"auto"`` and ``"local"`` are left to Ray.

    Raises:
        ClusterError: the address has no port, or no server accepts a connection there.
    """
    if address in (LOCAL, "auto"):
        return
    where = address.removeprefix("ray://")
    host, sep, port = where.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ClusterError(f"cannot reach Ray at {address!r}: expected auto, local or HOST:PORT (e.g. 127.0.0.1:6379)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=PROBE_SECONDS):
            pass
    except OSError as exc:
        raise ClusterError(
            f"cannot start or reach Ray at {address!r}: nothing accepts connections at {host}:{port} "
            f"({exc.strerror or type(exc).__name__}); is `ray start --head` running there?"
        ) from None


def _connect(ray: Any, address: str, workers: int) -> bool:
    """Start or join Ray unless this process already has; whether it did."""
    if ray.is_initialized():
        return False
    _probe(address)
    options: dict[str, Any] = {"logging_level": logging.ERROR, "log_to_driver": False, "runtime_env": runtime_env()}
    if address == LOCAL:
        options.update(num_cpus=max(1, workers), include_dashboard=False)
    ours = signals.installed()  # ray.init replaces SIGTERM's handler with sys.exit(SIGTERM)
    try:
        ray.init(address=address, **options)
    except SystemExit as exc:  # Ray's SIGTERM handler, while init ran
        _shutdown(ray)
        if ours and exc.code == signal.SIGTERM:
            raise signals.Interrupted(signal.SIGTERM) from None
        raise
    except Exception as exc:  # no cluster at the address, a refused connection, a bad address
        _shutdown(ray)
        text = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise ClusterError(f"cannot start or reach Ray at {address!r}: {type(exc).__name__}: {text}") from exc
    except BaseException:  # a stop signal while Ray starts: what it started goes too
        _shutdown(ray)
        raise
    finally:
        if ours:
            signals.install_again()
    return True


def _shutdown(ray: Any) -> None:
    """Disconnect (and end a local instance) after a failed or interrupted start."""
    try:
        ray.shutdown()
    except Exception:  # a start that got nowhere: nothing to end
        pass


def _tie_local_instance() -> TiedProcess | None:
    """A reaper that kills the local instance's processes should this process end without shutting it down.

    Ray ties its own processes to this one, but when this process is killed (SIGKILL) its
    dashboard and runtime-env agents outlive it by minutes; the reaper
    (:func:`agents.tied.start_tied`) kills every process of the instance still running
    then, each checked by its start time (a reused process id is left alone).  Linux
    only (/proc); None elsewhere, or when it cannot be started.
    """
    if not sys.platform.startswith("linux"):
        return None
    checks = [
        f's=$(cat /proc/{pid}/stat 2>/dev/null) && s=${{s##*) }} && set -- $s && [ "${{20}}" = {start} ] '
        f"&& kill -KILL {pid}"
        for pid, start in _descendants(os.getpid())
    ]
    try:
        return start_tied(
            ["sleep", "2147483647"],
            on_exit="; ".join(checks) or ":",
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    except OSError:
        return None


def _descendants(root: int) -> list[tuple[int, str]]:
    """(pid, start time in clock ticks) of every process below ``root``, read from /proc."""
    parents: dict[int, tuple[int, str]] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        parents[int(entry.name)] = (int(fields[1]), fields[19])
    found, frontier = [], {root}
    while frontier:
        children = {pid for pid, (ppid, _) in parents.items() if ppid in frontier}
        found += [(pid, parents[pid][1]) for pid in sorted(children)]
        frontier = children
    return found


def _cancel(ray: Any, refs: Sequence[Any]) -> None:
    """Cancel the tasks: interrupt the running ones, then end the workers of those still running.

    A running task first gets ``KeyboardInterrupt`` (it unwinds: the MPC's compiler is
    killed and its folder removed); whatever has not ended :data:`CANCEL_SECONDS` later is
    force-cancelled (its worker is killed).
    """
    if not refs:
        return
    for ref in refs:
        _cancel_one(ray, ref, force=False)
    try:
        _, running = ray.wait(list(refs), num_returns=len(refs), timeout=CANCEL_SECONDS)
    except Exception:  # the connection is going: force what is left
        running = list(refs)
    for ref in running:
        _cancel_one(ray, ref, force=True)


def _cancel_one(ray: Any, ref: Any, force: bool) -> None:
    try:
        ray.cancel(ref, force=force)
    except Exception:  # already finished or gone: nothing to stop
        pass


def run_on_ray(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    address: str,
    workers: int,
    label: Callable[[T], str],
    tick: Callable[[], None],
    failure: Callable[[str, BaseException], Exception],
    poll: Callable[[], None] | None = None,
) -> list[R]:
    """``[fn(t) for t in tasks]`` as Ray tasks.

    Args:
        fn: a module-level function of an importable module.
        tasks: its arguments.
        address: ``"auto"`` (a cluster started on this machine with ``ray start --head``),
            ``"local"`` (a private instance for this run, ``workers`` CPUs) or a cluster
            address (``host:port``, ``ray://host:port``).
        workers: the CPUs of a ``"local"`` instance (ignored when joining a cluster).
        label: names a task in the error message.
        tick: called once per finished task (the progress bar).
        failure: builds the error raised for a failed task from its label and exception.
        poll: called every :data:`POLL_SECONDS` while the tasks run (the progress lines).

    Raises:
        RayUnavailableError: Ray is not installed.
        ClusterError: Ray could not be started, or the cluster not reached.
        Exception: ``failure(...)`` of the first task that raised; the others are stopped.
        KeyboardInterrupt: Ctrl-C; the tasks are stopped first.
    """
    ray = import_ray(loopback=address == LOCAL)
    if not tasks:
        return []
    started = _connect(ray, address, workers)
    reaper = _tie_local_instance() if started and address == LOCAL else None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        refs = [remote.remote(task) for task in tasks]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list[Any] = [None] * len(tasks)
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=len(pending), timeout=POLL_SECONDS)
                for ref in done:
                    i = index[ref]
                    try:
                        results[i] = ray.get(ref)
                    except ray.exceptions.RayTaskError as exc:
                        cause = exc.cause if isinstance(getattr(exc, "cause", None), BaseException) else exc
                        raise failure(label(tasks[i]), cause) from exc
                    except ray.exceptions.RayError as exc:  # a worker died, a task was lost
                        raise failure(label(tasks[i]), exc) from exc
                    tick()
                if poll is not None:
                    poll()
        except BaseException:  # a failed task or Ctrl-C: stop the rest now
            _cancel(ray, pending)
            raise
        return results
    finally:
        if reaper is not None:
            reaper.kill()  # first: an ended reaper kills nothing
        if started:
            ray.shutdown()
