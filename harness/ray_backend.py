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
Ctrl-C does the same and raises :class:`KeyboardInterrupt`.  A Ray instance this process
started (``"local"``) is shut down afterwards; from a cluster it joined, only this process
disconnects.

A ``"local"`` instance stays on the loopback interface: Ray's own switch
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (set here, unless already set, before Ray is
imported) makes Ray use 127.0.0.1 as the node's address instead of the machine's network
address, which only a cluster of several machines needs.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

import agents
import harness
import omr_gym

__all__ = ["LOCAL", "ClusterError", "RayUnavailableError", "import_ray", "run_on_ray", "runtime_env"]

T = TypeVar("T")
R = TypeVar("R")
#: The address that starts a private Ray instance on this machine for the run.
LOCAL = "local"
POLL_SECONDS = 0.1  # how often the driver wakes while the tasks run (Ctrl-C lands then)
#: How long to wait for a TCP connection to an explicit head address before giving up.
PROBE_SECONDS = 5.0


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
    try:
        ray.init(address=address, **options)
    except Exception as exc:  # no cluster at the address, a refused connection, a bad address
        text = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise ClusterError(f"cannot start or reach Ray at {address!r}: {type(exc).__name__}: {text}") from exc
    return True


def _cancel(ray: Any, refs: Sequence[Any]) -> None:
    """Cancel the tasks, ending the workers of running ones, without waiting for them."""
    for ref in refs:
        try:
            ray.cancel(ref, force=True)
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
        except BaseException:  # a failed task or Ctrl-C: stop the rest now
            _cancel(ray, pending)
            raise
        return results
    finally:
        if started:
            ray.shutdown()
