"""One episode of a controller on the env: the project's single rollout loop.

Evaluation, training, behaviour cloning, the benchmarks and the tests all call
:func:`rollout`.  It returns an :class:`Episode`: the paper's metrics (Table 1's indices,
:mod:`omr_gym.metrics`), the episode's end, and optionally the trace for the figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from omr_gym.controller import Controller
from omr_gym.metrics import EpisodeMetrics, EpisodeRecorder
from omr_gym.observation import action_from_speed
from omr_gym.paths import Path
from omr_gym.validation import finite_float, positive_int

__all__ = ["Episode", "check_action_space", "rollout"]


def check_action_space(env: Any) -> None:
    """Refuse a wrapper chain that rescaled the env's action space (``RescaleAction``).

    An agent's u_R in m/s is mapped onto the env's *own* action (its ``action_scale``); a
    wrapper that moved the bounds would reinterpret that action, so the robot would get
    another speed.  Unbounded spaces (``ClipAction``) keep the mapping and are accepted.

    Raises:
        ValueError: the outer action space has other finite bounds than the env's own.
    """
    outer, inner = env.action_space, env.unwrapped.action_space
    if outer is inner or not isinstance(outer, gym.spaces.Box) or not isinstance(inner, gym.spaces.Box):
        return
    if not (np.all(np.isfinite(outer.low)) and np.all(np.isfinite(outer.high))):
        return
    if outer.shape != inner.shape or not (np.allclose(outer.low, inner.low) and np.allclose(outer.high, inner.high)):
        raise ValueError(
            f"a wrapper rescaled the env's action space from [{float(inner.low.flat[0]):g}, "
            f"{float(inner.high.flat[0]):g}] to [{float(outer.low.flat[0]):g}, {float(outer.high.flat[0]):g}], "
            "so an agent's u_R would reach the robot as another speed: build the env with action_scale='unit' "
            "(actions in [-1, 1]) instead of RescaleAction"
        )


def _speed(name: str, value: Any) -> float:
    """An agent's u_R as a float: a real number or a one-element array of one."""
    if isinstance(value, np.ndarray) and value.size == 1 and value.ndim <= 1:
        value = value.reshape(()).item() if value.dtype.kind in "fiu" else value
    try:
        return finite_float(f"{name}'s u_R (m/s)", value)
    except ValueError as exc:
        raise ValueError(f"{exc} (return a float from act)") from None


@dataclass(frozen=True)
class Episode:
    """What one rollout gives.

    Attributes:
        metrics: Table 1's indices, the episode cost and the saturated steps.
        path: the episode's path (``info["path"]`` at reset).
        terminated: whether the env terminated the episode (off the path, or at the end
            of an open path); False when it was truncated or ``max_steps`` ran out.
        end_reason: ``"off path"``, ``"path end"`` or None.
        travel: s(T) - s(0), m (the same as ``metrics.travel_distance``).
        final_info: the last step's ``info`` (the reset's when no step was taken).
        trace: the recorder's arrays (:meth:`EpisodeRecorder.trace`), or None.
    """

    metrics: EpisodeMetrics
    path: Path
    terminated: bool
    end_reason: str | None
    final_info: dict[str, Any]
    trace: dict[str, np.ndarray] | None = None

    @property
    def cost(self) -> float:
        """The episode cost, minus the return (sum of the stage costs)."""
        return self.metrics.episode_cost

    @property
    def travel(self) -> float:
        """s(T) - s(0) in m."""
        return self.metrics.travel_distance

    @property
    def steps(self) -> int:
        """Steps taken."""
        return self.metrics.steps


def rollout(
    env: gym.Env,
    agent: Controller,
    *,
    seed: int | None = None,
    options: dict[str, Any] | None = None,
    max_steps: int | None = None,
    trace: bool = False,
    action_dtype: type[np.floating] = np.float64,
) -> Episode:
    """Run ``agent`` on ``env`` for one episode.

    Args:
        env: an ``OMRPathFollow-v0`` env (wrapped or not).
        agent: anything with ``reset()`` and ``act(observation, info) -> u_R`` (m/s; the
            rollout maps it onto the env's action under ``action_scale="unit"``).
        seed: the reset seed (the random start, and the curve on ``path="random"``).
        options: reset options (``{"scenario": "paper"}``, ``"pose"``, ``"s"``).
        max_steps: stop after this many steps even if the env has not ended the episode
            (None: until it terminates or truncates).
        trace: keep the per-step arrays for plotting.
        action_dtype: the dtype of the action array passed to ``env.step`` (float32 is
            what RL libraries send; float64, the default, passes u_R exactly).

    Returns:
        The :class:`Episode`.

    Raises:
        ValueError: a wrapper rescaled the env's action space (:func:`check_action_space`).
    """
    limit = None if max_steps is None else positive_int("max_steps", max_steps)
    check_action_space(env)
    cfg = env.unwrapped.config  # type: ignore[attr-defined]
    obs, info = env.reset(seed=seed, options=options)
    path = info["path"]
    recorder = EpisodeRecorder(cfg.u_ref)
    recorder.reset(info)
    agent.reset()
    terminated, steps = False, 0
    while limit is None or steps < limit:
        u_R = _speed("agent.act", agent.act(obs, info))
        action = np.array([action_from_speed(cfg, u_R)], dtype=action_dtype)
        obs, reward, terminated, truncated, info = env.step(action)
        recorder.step(info["action"], float(reward), info, cfg.dt)
        steps += 1
        if terminated or truncated:
            break
    reason = None
    if terminated:
        reason = "off path" if info.get("off_path") else "path end" if info.get("path_end") else "terminated"
    return Episode(
        metrics=recorder.metrics(),
        path=path,
        terminated=bool(terminated),
        end_reason=reason,
        final_info=info,
        trace=recorder.trace() if trace else None,
    )
