"""Rollouts of an evaluation: one (agent, seed) task, the grid of them, and the seeds' mean.

Each task is one :func:`omr_gym.rollout.rollout` of a catalogue agent on a fresh env
(:func:`run_episode`).  :func:`run_grid` runs tasks in this process, across processes or
on a Ray cluster (:mod:`harness.ray_backend`); a failing task, Ctrl-C or SIGTERM stops the
others at once (queued tasks are cancelled and the worker processes ended), so none waits
for the rest of the grid.  Every task is seeded, so the three give the same numbers.

The pool's workers are set up by :func:`harness.signals.worker_init`: they leave Ctrl-C to
this process, unwind and end on SIGTERM, die with this process however it ends (SIGKILL
included), and keep their temporary files (the MPC's builds) in one folder that is removed
with the pool.

Progress (:class:`Progress`): a live bar on stderr when it is a terminal, else one plain line
every :data:`PROGRESS_SECONDS` (``rollouts 120/400, 31 s, ~72 s left``), the same in the
serial, pool and Ray paths.

Every episode counts its ``guard_steps``: the steps at which the wheel-limit guard
(:class:`omr_gym.guard.GuardedAgent`) would have lowered the agent's u_R, i.e. commanded a
wheel over the limit the controller knows (``info["max_feasible_speed"]``).  An agent without
any is unchanged by the guard, so its episodes are also its guarded ones.  User agents are
tried on the env before any rollout (:func:`check_agents`).
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_EXCEPTION, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from multiprocessing.process import BaseProcess
from typing import Any, TypeVar

import numpy as np

from harness import signals
from harness.catalogue import AgentKind, AgentSpec, load_policy, make_agent, make_env
from harness.settings import EvalConfig, EvaluationError
from omr_gym.backend import MATH
from omr_gym.control_law import pose_from_errors, tracking_errors
from omr_gym.controller import Controller
from omr_gym.guard import GuardedAgent
from omr_gym.path_spec import make_path
from omr_gym.paths import Path
from omr_gym.robot import RobotParams
from omr_gym.rollout import rollout
from omr_gym.scenarios import SCENARIOS, float_frame

__all__ = [
    "GUARD_STEPS",
    "PROGRESS_SECONDS",
    "EpisodeResult",
    "EvaluationRun",
    "GuardWatch",
    "Progress",
    "RolloutError",
    "Task",
    "aggregate",
    "breaks_limit",
    "check_agents",
    "run_episode",
    "run_evaluation",
    "run_grid",
    "start_options",
]

T = TypeVar("T")
R = TypeVar("R")
Number = int | float
POLL_SECONDS = 0.1  # how often the parent wakes while the workers run
#: Seconds a stopped worker has to end after SIGTERM before it is killed (SIGKILL).
STOP_SECONDS = 2.0
#: The prefix of the workers' temporary folder (the MPC's builds), removed with the pool.
WORKERS_PREFIX = "omr-eval-workers-"
#: Seconds between two plain progress lines when stderr is not a terminal.
PROGRESS_SECONDS = 5.0
#: The episode statistic: steps at which the wheel-limit guard would have lowered u_R.
GUARD_STEPS = "guard_steps"


class RolloutError(RuntimeError):
    """A rollout raised; the message is one line naming the task and the exception."""


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode, as reporting needs it.

    Attributes:
        metrics: :class:`~omr_gym.metrics.EpisodeMetrics` as a dict.
        stats: the agent's own numbers (the MPC's solve times), without the metrics' names.
        end_reason: ``"off path"``, ``"path end"`` or None when the episode ran its time.
        robot: the env's robot (for the figures).
        u_ref: the env's reference speed in m/s.
        trace: the recorder's arrays, or None when not kept.
        path: the episode's path, or None when the trace was not kept.
    """

    metrics: dict[str, Number]
    stats: dict[str, Number]
    end_reason: str | None
    robot: RobotParams
    u_ref: float
    trace: dict[str, np.ndarray] | None = None
    path: Path | None = None


@dataclass(frozen=True)
class Task:
    """One rollout of the grid: ``spec`` under ``config`` from ``seed``'s start."""

    spec: AgentSpec
    config: EvalConfig
    seed: int | None = None
    keep_trace: bool = True

    @property
    def label(self) -> str:
        """``"MPC15"``, ``"MPC15 seed 3"`` or ``"PPO (guarded) seed 3"``."""
        return self.spec.label if self.seed is None else f"{self.spec.label} seed {self.seed}"


@dataclass(frozen=True)
class EvaluationRun:
    """Every agent's results.json entry and first episode (for the figures), in column order."""

    entries: dict[str, dict[str, Any]]
    episodes: dict[str, EpisodeResult]


def _paper_start_errors() -> tuple[float, float, float]:
    """(x_e, y_e, theta_e) of the paper's start on the figure-eight, in m, m, rad."""
    sc = SCENARIOS["paper"]
    frame = make_path("eight").frame(np.array(sc.s0))
    x_e, y_e, _ = tracking_errors(sc.x, sc.y, 0.0, frame)
    if sc.theta_e is None:
        raise ValueError("the paper's scenario gives theta_e")
    return float(x_e), float(y_e), float(sc.theta_e)


def start_options(env: Any, config: EvalConfig, seed: int | None) -> tuple[int | None, dict[str, Any] | None]:
    """(reset seed, reset options) of the run's start (:attr:`EvalConfig.start`).

    The paper's start is reset with seed 0: the start is fixed, and a perturbed plant
    draws its episode from that seed (the nominal env draws nothing there).  For
    ``"paper-errors"`` the env is reset once (seed 0) to read its path: the paper's
    initial error is placed in the frame at s = 0, and resetting again with the same
    seed keeps the same path on ``path="random"``.
    """
    if config.start == "paper":
        return 0, {"scenario": "paper"}
    if config.start == "random":
        return seed, None
    _, info = env.reset(seed=0)
    x_e, y_e, theta_e = _paper_start_errors()
    return 0, {"pose": pose_from_errors(float_frame(info["path"], 0.0), x_e, y_e, theta_e, MATH), "s": 0.0}


class _Reply:
    """A controller that answers with the last u_R it was given (for :class:`GuardWatch`)."""

    u_R = 0.0

    def reset(self) -> None:
        """Nothing to reset."""

    def act(self, observation: Any, info: dict[str, Any]) -> float:
        """The u_R given last, m/s."""
        return self.u_R


class GuardWatch:
    """Passes an agent's u_R through unchanged and counts the steps the wheel-limit guard would lower it.

    The count asks :class:`omr_gym.guard.GuardedAgent` itself what it would send, so the rule
    is the guard's.
    """

    def __init__(self, agent: Controller) -> None:
        self.agent = agent
        self._reply = _Reply()
        self._guard = GuardedAgent(self._reply)
        self.guard_steps = 0

    def reset(self) -> None:
        """Reset the agent and the count."""
        self.agent.reset()
        self.guard_steps = 0

    def act(self, observation: Any, info: dict[str, Any]) -> Any:
        """The agent's u_R, unchanged; counts it when the wheel-limit guard would lower it."""
        u = self.agent.act(observation, info)
        try:
            self._reply.u_R = float(u)
        except (TypeError, ValueError):
            return u  # not a number: the rollout refuses it with its own message
        if self._guard.act(observation, info) < self._reply.u_R:
            self.guard_steps += 1
        return u

    def stats(self) -> dict[str, Any]:
        """The agent's own stats and :data:`GUARD_STEPS`."""
        own = dict(self.agent.stats()) if hasattr(self.agent, "stats") else {}
        return {**own, GUARD_STEPS: self.guard_steps}


def _agent_stats(agent: Any, metrics: Mapping[str, Number]) -> dict[str, Number]:
    """The agent's numeric ``stats()``.

    Names the metrics already use (the MPC's "steps") are the same quantity, and the
    metrics' value is kept.
    """
    if not hasattr(agent, "stats"):
        return {}
    return {
        k: (int(v) if isinstance(v, (int, np.integer)) else float(v))
        for k, v in dict(agent.stats()).items()
        if isinstance(v, (int, float, np.number)) and not isinstance(v, bool) and k not in metrics
    }


def run_episode(spec: AgentSpec, config: EvalConfig, seed: int | None = None, keep_trace: bool = True) -> EpisodeResult:
    """Roll out one episode of ``spec`` under ``config`` with :func:`omr_gym.rollout.rollout`.

    Args:
        spec: the agent.
        config: the run (path, start, length, perturbation).
        seed: the random start's seed (``config.seeds`` not empty), else unused.
        keep_trace: keep the trace and the path for the figures.

    The agent runs behind the wheel-limit guard when ``spec.guarded``; the stats hold its
    :data:`GUARD_STEPS`.
    """
    agent = load_policy(spec) if spec.kind == AgentKind.POLICY else None
    observation = getattr(agent, "observation", spec.observation or "errors")
    env = make_env(spec, config.path, config.steps, observation=observation, **config.env_options)
    try:
        if agent is None:
            agent = make_agent(spec, env)
        check_env = getattr(agent, "check_env", None)
        if callable(check_env):  # a policy: its spaces against this env's
            check_env(env)
        watch = GuardWatch(GuardedAgent(agent) if spec.guarded else agent)
        cfg = env.unwrapped.config  # type: ignore[attr-defined]
        reset_seed, options = start_options(env, config, seed)
        episode = rollout(env, watch, seed=reset_seed, options=options, max_steps=config.steps, trace=keep_trace)
        metrics = episode.metrics.as_dict()
        return EpisodeResult(
            metrics=metrics,
            stats=_agent_stats(watch, metrics),
            end_reason=episode.end_reason,
            robot=cfg.robot,
            u_ref=cfg.u_ref,
            trace=episode.trace,
            path=episode.path if keep_trace else None,
        )
    finally:
        env.close()


def breaks_limit(episodes: Sequence[EpisodeResult]) -> bool:
    """Whether an agent commanded a wheel over the limit it knows in any of ``episodes`` (:data:`GUARD_STEPS`)."""
    return any(ep.stats.get(GUARD_STEPS, 0) > 0 for ep in episodes)


def check_agents(config: EvalConfig) -> None:
    """Try every policy and user controller of ``config`` for one step, before any rollout.

    Each is built as its tasks build it (the zip loaded and checked against the env's spaces,
    the controller's module imported and its factory called) on the run's first start, and
    acts once on the reset observation through :func:`omr_gym.rollout.rollout`.  The
    catalogue's other agents (constant speeds, FS, the MPCs) need no such check.

    Raises:
        EvaluationError: one line naming the agent, where it comes from and what failed.
    """
    one_step = dataclasses.replace(config, episode_seconds=config.dt)
    seed = config.seeds[0] if config.seeds else None
    for spec in config.agents:
        if spec.kind not in (AgentKind.POLICY, AgentKind.CONTROLLER):
            continue
        try:
            run_episode(spec, one_step, seed, keep_trace=False)
        except Exception as exc:  # whatever the user's code raises, as one line before any rollout
            text = " ".join(str(exc).split()) or "(no message)"
            kind = "" if isinstance(exc, ValueError) else f"{type(exc).__name__}: "
            where = spec.source or spec.model
            raise EvaluationError(f"agent {spec.name}{f' ({where})' if where else ''}: {kind}{text}") from None


def _run_task(task: Task) -> EpisodeResult:
    return run_episode(task.spec, task.config, task.seed, task.keep_trace)


def _kill(proc: BaseProcess, signum: int) -> None:
    """Send ``signum`` to a worker's process group (the worker and what it started)."""
    if proc.pid is None:
        return
    try:
        if hasattr(os, "killpg") and os.getpgid(proc.pid) == proc.pid:
            os.killpg(proc.pid, signum)
            return
    except ProcessLookupError:
        return
    if signum == signal.SIGKILL:
        proc.kill()
    else:
        proc.terminate()


def _stop(pool: ProcessPoolExecutor) -> None:
    """Cancel the queued tasks and end the running ones without waiting for them to finish.

    SIGTERM first (a worker unwinds: its compiler killed, its folders removed), SIGKILL for
    a worker still alive :data:`STOP_SECONDS` later.
    """
    # The executor has no way to stop a running task; its worker processes are private.
    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        _kill(proc, signal.SIGTERM)
    deadline = time.monotonic() + STOP_SECONDS
    for proc in processes:
        proc.join(timeout=max(0.0, deadline - time.monotonic()))
    for proc in processes:
        if proc.is_alive():
            _kill(proc, signal.SIGKILL)
            proc.join(timeout=1.0)


def _failure(label: str, exc: BaseException) -> RolloutError:
    text = " ".join(str(exc).split()) or "(no message)"
    return RolloutError(f"rollout {label} failed: {type(exc).__name__}: {text}")


def _run_serial(
    fn: Callable[[T], R], tasks: Sequence[T], label: Callable[[T], str], tick: Callable[[], None]
) -> list[R]:
    results = []
    for task in tasks:
        try:
            results.append(fn(task))
        except Exception as exc:
            raise _failure(label(task), exc) from exc
        tick()
    return results


def _collect(futures: dict[Future[R], int], results: list[Any], labels: list[str], tick: Callable[[], None]) -> None:
    """Fill ``results`` as futures finish; raise at the first failure."""
    pending = set(futures)
    while pending:
        # A timeout, not a blocking wait: Ctrl-C may land on another thread of this process,
        # and the main thread only runs the handler when it wakes.
        done, pending = wait(pending, timeout=POLL_SECONDS, return_when=FIRST_EXCEPTION)
        for fut in done:
            i = futures[fut]
            exc = fut.exception()
            if exc is not None:
                raise _failure(labels[i], exc) from exc
            results[i] = fut.result()
            tick()


def _run_parallel(
    fn: Callable[[T], R], tasks: Sequence[T], workers: int, label: Callable[[T], str], tick: Callable[[], None]
) -> list[R]:
    results: list[Any] = [None] * len(tasks)
    tmpdir = tempfile.mkdtemp(prefix=WORKERS_PREFIX)
    pool: ProcessPoolExecutor | None = None
    try:
        with signals.blocked():  # the workers start deaf to signals until worker_init
            # Spawned, not forked: this process has run the torch policies for their check step,
            # and a forked child inherits torch's thread pool locked (its first forward pass hangs).
            pool = ProcessPoolExecutor(
                max_workers=min(workers, len(tasks)),
                mp_context=multiprocessing.get_context("spawn"),
                initializer=signals.worker_init,
                initargs=(os.getpid(), tmpdir),
            )
            futures = {pool.submit(signals.run_in_worker, fn, t): i for i, t in enumerate(tasks)}
        _collect(futures, results, [label(t) for t in tasks], tick)
    except BaseException:  # a failed rollout or a stop signal: end the rest now, not after the queue
        if pool is not None:
            _stop(pool)
        raise
    else:
        pool.shutdown(wait=True)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return results


class Progress:
    """A grid's progress on stderr: a live bar on a terminal, else a plain line every few seconds.

    Args:
        total: the number of tasks.
        desc: what they are (``"rollouts"``).
        enabled: None: the bar on a terminal, plain lines otherwise; True: the bar; False: nothing.
        stream: where to write (default ``sys.stderr``).
        interval: seconds between two plain lines (default :data:`PROGRESS_SECONDS`).
        threaded: the plain lines come from a thread of their own, also while a long task
            runs in this process; False: from :meth:`poll`, which a loop that wakes often
            calls (the Ray path: a thread running while Ray starts its local instance left
            processes of that instance running after a SIGKILL of this process).

    Call :meth:`update` as tasks finish and :meth:`close` at the end (the lines stop at once).
    A plain line reads ``rollouts 120/400, 31 s, ~72 s left`` (the estimate once a task has
    finished), also while a long task runs and none finishes.
    """

    def __init__(
        self,
        total: int,
        desc: str = "rollouts",
        enabled: bool | None = None,
        stream: Any = None,
        interval: float | None = None,
        threaded: bool = True,
    ) -> None:
        self.total, self.desc, self.done = total, desc, 0
        self._every: float | None = None  # the interval of the polled lines
        self._last = time.monotonic()
        self._stream = sys.stderr if stream is None else stream
        self._start = time.monotonic()
        self._bar: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        terminal = bool(getattr(self._stream, "isatty", lambda: False)())
        if enabled or (enabled is None and terminal):
            from tqdm import tqdm  # the bar only; keeps the import of this module light

            self._bar = tqdm(total=total, desc=desc, unit="episode", file=self._stream)
        elif enabled is None:
            every = PROGRESS_SECONDS if interval is None else interval
            if threaded:
                self._thread = threading.Thread(target=self._lines, args=(every,), daemon=True, name="progress")
                self._thread.start()
            else:
                self._every = every

    def line(self) -> str:
        """The plain line now: done/total, elapsed s and, once a task has finished, the time left."""
        elapsed = time.monotonic() - self._start
        text = f"{self.desc} {self.done}/{self.total}, {elapsed:.0f} s"
        if 0 < self.done < self.total:
            text += f", ~{elapsed / self.done * (self.total - self.done):.0f} s left"
        return text

    def _lines(self, interval: float) -> None:
        while not self._stop.wait(interval):
            print(self.line(), file=self._stream, flush=True)

    def poll(self) -> None:
        """Print the plain line if the interval has passed since the last (without the thread)."""
        now = time.monotonic()
        if self._every is not None and not self._stop.is_set() and now - self._last >= self._every:
            self._last = now
            print(self.line(), file=self._stream, flush=True)

    def update(self, n: int = 1) -> None:
        """``n`` more tasks finished."""
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
        self.poll()

    def close(self) -> None:
        """Stop the lines or close the bar."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._bar is not None:
            self._bar.close()


def run_grid(
    fn: Callable[[T], R],
    tasks: Sequence[T],
    workers: int = 1,
    progress: bool | None = None,
    label: Callable[[T], str] = str,
    ray_address: str | None = None,
    desc: str = "rollouts",
) -> list[R]:
    """``[fn(t) for t in tasks]``, across ``workers`` processes when more than one, or on Ray.

    Args:
        fn: a module-level function (it is pickled to the workers).
        tasks: its arguments.
        workers: processes (1: in this process); with ``ray_address="local"`` the CPUs of
            the Ray instance started here.
        progress: :class:`Progress` on stderr (None: a bar on a terminal, plain lines
            otherwise; True: the bar; False: nothing).
        label: names a task in the error message.
        ray_address: run the tasks on this Ray cluster (:func:`harness.ray_backend.run_on_ray`)
            instead of the process pool; None: the pool.
        desc: what the tasks are, for the progress.

    Raises:
        RolloutError: a task raised; the other tasks are stopped first.
        KeyboardInterrupt: Ctrl-C; the other tasks are stopped first.
        harness.ray_backend.RayUnavailableError: ``ray_address`` without Ray installed.
    """
    bar = Progress(len(tasks), desc, progress, threaded=ray_address is None)
    try:
        if ray_address is not None:
            from harness.ray_backend import run_on_ray  # Ray: imported only when a cluster is used

            return run_on_ray(fn, tasks, ray_address, workers, label, bar.update, _failure, poll=bar.poll)
        if workers > 1 and len(tasks) > 1:
            return _run_parallel(fn, tasks, workers, label, bar.update)
        return _run_serial(fn, tasks, label, bar.update)
    finally:
        bar.close()


def aggregate(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """One results.json entry from one or more episodes of an agent.

    One episode: its metrics and stats.  Several: the mean of each number, with the sample
    standard deviation (ddof = 1) under ``<key>_std``, and ``seeds`` = their count.
    Episodes the env ended early are counted (``terminated_episodes``) with their reasons.
    """
    rows = [{**ep.metrics, **ep.stats} for ep in episodes]
    keys = [k for k in rows[0] if all(k in r for r in rows)]
    entry: dict[str, Any] = {}
    if len(rows) == 1:
        entry = {k: rows[0][k] for k in keys}
    else:
        for k in keys:
            values = np.array([r[k] for r in rows], dtype=float)
            entry[k] = float(values.mean())
            entry[f"{k}_std"] = float(values.std(ddof=1))
        entry["seeds"] = len(rows)
    stopped = [ep.end_reason for ep in episodes if ep.end_reason]
    if stopped:
        entry["terminated_episodes"] = len(stopped)
        entry["termination"] = sorted(set(stopped))
    return entry


def _task_label(task: Task) -> str:
    return task.label


def run_evaluation(config: EvalConfig, progress: bool | None = None) -> EvaluationRun:
    """Run every agent of ``config`` over its seeds (:func:`run_grid`) and aggregate them.

    Args:
        config: the run.
        progress: the progress on stderr (:class:`Progress`: None a bar on a terminal, plain
            lines otherwise; True the bar; False nothing).

    Returns:
        The entries and each agent's first episode (with its trace and path).
    """
    seeds: list[int | None] = list(config.seeds) if config.seeds else [None]
    tasks = [Task(spec, config, seed, i == 0) for spec in config.agents for i, seed in enumerate(seeds)]
    results = run_grid(_run_task, tasks, config.workers, progress, label=_task_label, ray_address=config.ray_address)
    n = len(seeds)
    entries, episodes = {}, {}
    for j, spec in enumerate(config.agents):
        eps = results[j * n : (j + 1) * n]
        entries[spec.name] = aggregate(eps)
        episodes[spec.name] = eps[0]
    return EvaluationRun(entries, episodes)
