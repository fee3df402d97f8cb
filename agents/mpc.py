"""The MPC expert: the forward velocity u_R that the paper's MPC chooses (Section 4.1, Eq. 11-12).

At every sampling instant :class:`MPCAgent` solves, for the current pose and arc length, the
NLP of :mod:`agents.mpc_model` (the paper's cost over N steps, the env's own step as the
prediction, the wheel limit at every predicted instant) with the solver of :mod:`agents.sqp`;
the first input is sent, the rest warm-starts the next solve.

Two parts are not in the paper; without them the robot parks far off the path from some starts
(stopping is a stationary point of a finite horizon's cost when every move first raises the
next N errors).  The terminal cost V_f (:func:`terminal_residuals`) is the law's cost-to-go at
u_ref, from its Lyapunov function; the progress bound keeps the first input above
``progress_speed`` (u_ref / 2) or the wheel limit, whichever is lower (docs/mpc.md).

If a solve fails (iteration limit, infeasible QP, a point that breaks the wheel limit, a
CasADi error), the agent sends the safe speed min(u_ref, largest feasible u_R) and counts a
failure; malformed ``info`` raises ``ValueError``.  Whatever is sent passes through
:func:`omr_gym.guard.guard_speed`, so the commanded wheels stay within q_max at the current
state, also after the cast to the action space's float32.

The modules of the MPC:

- :mod:`agents.mpc_settings`: :class:`MPCSettings`, :data:`MPC_PRESETS`;
- :mod:`agents.mpc_model`: the problem, the terminal cost, the prediction's :class:`Structure`,
  :func:`horizon_expressions`, :func:`reference_nlp`;
- :mod:`agents.sqp`: the SQP (and the ``nlpsol`` references) for one path, :class:`MPCSolution`;
- :mod:`agents.jit`: the compiler and the per-process cache of compiled model functions;
- this module: the agent, and :func:`read_state` (what it reads from ``info``).

Their public names are importable from here as well.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import fields, replace
from typing import Any

import numpy as np

from agents.mpc_model import (
    NOMINAL,
    HorizonExpressions,
    Problem,
    Structure,
    horizon_expressions,
    problem_for_env,
    reference_nlp,
    terminal_residuals,
)
from agents.mpc_settings import MPC_PRESETS, SOLVERS, MPCSettings
from agents.sqp import MPCSolution, MPCSolver
from omr_gym.backend import MATH
from omr_gym.guard import guard_speed
from omr_gym.validation import is_number

__all__ = [
    "MPC_PRESETS",
    "NOMINAL",
    "SOLVERS",
    "HorizonExpressions",
    "MPCAgent",
    "MPCSettings",
    "MPCSolution",
    "MPCSolver",
    "Problem",
    "Structure",
    "horizon_expressions",
    "problem_for_env",
    "read_state",
    "reference_nlp",
    "terminal_residuals",
]


def read_state(info: dict[str, Any]) -> tuple[np.ndarray, float]:
    """The state (x, y, theta, s) and the largest feasible u_R from an env's ``info``.

    Raises:
        ValueError: naming the key, if ``pose`` is missing, not three finite numbers, ``s``
            is missing or not a finite number, or ``max_feasible_speed`` is missing or not a
            positive finite number.
    """
    if "pose" not in info:
        raise ValueError("info['pose'] is missing: the MPC needs the pose (x, y, theta)")
    try:
        pose = np.asarray(info["pose"], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"info['pose'] must be three numbers (x, y, theta), got {info['pose']!r}") from None
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"info['pose'] must be three finite numbers (x, y, theta), got {info['pose']!r}")
    state = np.empty(4)
    state[:3] = pose
    state[3] = _finite_number(info, "s", "the arc length s in m")
    u_feasible = _finite_number(info, "max_feasible_speed", "the largest feasible u_R in m/s")
    if not u_feasible > 0:
        raise ValueError(f"info['max_feasible_speed'] must be a positive speed in m/s, got {u_feasible!r}")
    return state, u_feasible


def _finite_number(info: dict[str, Any], key: str, meaning: str) -> float:
    if key not in info:
        raise ValueError(f"info[{key!r}] is missing: the MPC needs {meaning}")
    value = info[key]
    if not (is_number(value) or (isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iuf")):
        raise ValueError(f"info[{key!r}] must be a finite number ({meaning}), got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"info[{key!r}] must be a finite number ({meaning}), got {value!r}")
    return number


class MPCAgent:
    """The paper's MPC (Section 4.1): chooses u_R in m/s by solving Eq. 11-12 every step.

    Build it with :meth:`from_env`; then ``reset()`` per episode and ``act(observation, info)``
    per step.  It reads the pose, s and largest feasible u_R from ``info`` and the model from
    ``env.unwrapped.config`` and the path (``info["path"]`` at reset, which changes on
    ``path="random"``: the solver is rebuilt, or taken from a cache, when it does).
    """

    def __init__(self, env, settings: MPCSettings | None = None) -> None:
        if settings is not None and not isinstance(settings, MPCSettings):
            raise ValueError(f"settings must be an MPCSettings (checked when built), got {settings!r}")
        self.settings = MPCSettings() if settings is None else settings
        self._env = env.unwrapped
        cfg = self._env.config
        self.u_ref = float(cfg.u_ref)
        progress = self.settings.progress_speed
        self._progress_speed = 0.5 * self.u_ref if progress is None else float(progress)
        u_max = cfg.u_max if self.settings.u_max is None else self.settings.u_max
        if self.settings.u_min > u_max:
            raise ValueError(f"MPCSettings.u_min ({self.settings.u_min}) exceeds u_max ({u_max})")
        self._models: dict[int, tuple[Any, MPCSolver]] = {}
        self._model: MPCSolver | None = None
        self._path = None
        self.last_solution: MPCSolution | None = None
        self.reset()

    @classmethod
    def from_env(cls, env, horizon: int = 15, **settings) -> MPCAgent:
        """An MPC for ``env`` (wrapped or not) with horizon N = ``horizon`` steps.

        Args:
            env: the ``OMRPathFollow-v0`` env (wrapped or not); its config fixes the model.
            horizon: N, steps.
            **settings: other :class:`MPCSettings` fields.

        Raises:
            ValueError: for an unknown or out-of-range setting.
        """
        valid = {f.name for f in fields(MPCSettings)}
        unknown = set(settings) - valid
        if unknown:
            raise ValueError(f"unknown MPC settings {sorted(unknown)}; valid: {sorted(valid)}")
        return cls(env, MPCSettings(horizon=horizon, **settings))

    @property
    def horizon(self) -> int:
        """N, the prediction and control horizon in steps."""
        return int(self.settings.horizon)

    @property
    def n_inputs(self) -> int:
        """The number of inputs the solver chooses (N; fewer when commands are in flight)."""
        return self.horizon

    def reset(self) -> None:
        """Forget the warm start and clear the episode statistics."""
        N = self.n_inputs
        self._warm: np.ndarray | None = None
        self._lam_g, self._lam_x = np.zeros(3 * N), np.zeros(N)
        self._solve_ms: list[float] = []
        self._solve_cpu_ms: list[float] = []  # CPU time of this thread: without time lost to preemption
        self._iterations: list[int] = []
        self._exact_hessian_solves = 0
        self._failures = 0
        self._progress_steps = 0
        self._steps = 0

    # ---------------------------------------------------------------- model cache
    def _use_path(self, path) -> MPCSolver:
        if path is self._path and self._model is not None:
            return self._model
        entry = self._models.get(id(path))
        if entry is None or entry[0] is not path:
            model = MPCSolver(problem_for_env(self._env, self.settings, path), self.settings)
            if len(self._models) >= 8:  # path="random" draws a new curve every reset
                self._models.pop(next(iter(self._models)))
            self._models[id(path)] = (path, model)
        else:
            model = entry[1]
        if path is not self._path:
            self._warm = None
        self._path, self._model = path, model
        return model

    @property
    def model(self) -> MPCSolver:
        """The current path's model (built on first use)."""
        return self._use_path(self._path if self._path is not None else self._env.path)

    # ---------------------------------------------------------------- acting
    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """u_R in m/s for the state the env reported in ``info``.

        Args:
            observation: the env's observation (unused: the MPC reads the state from ``info``).
            info: the env's info with ``"pose"`` (x, y, theta), ``"s"``, ``"max_feasible_speed"``
                and, after a reset, ``"path"``.

        Returns:
            The first optimal input, limited by :func:`omr_gym.guard.guard_speed` so that the
            commanded wheels stay within q_max also after a cast to float32; the guarded safe
            speed min(u_ref, largest feasible u_R) if the solver fails (counted in ``stats()``).

        Raises:
            ValueError: if ``pose``, ``s`` or ``max_feasible_speed`` is missing or malformed
                (the message names the key).
        """
        state, u_feasible = read_state(info)
        path = info.get("path")
        model = self._use_path(path if path is not None else (self._path or self._env.path))
        safe = min(self.u_ref, u_feasible, model.problem.u_max)
        floor = float(guard_speed(min(self._progress_speed, model.problem.u_max), u_feasible, MATH))
        self._steps += 1
        sol = self._timed_solve(model, state, safe, floor)
        u = self._accept(sol, safe, floor, model.problem.u_max)
        # Last guard: the wheel limit at the current state in closed form, with the float32 margin.
        return float(guard_speed(u, u_feasible, MATH))

    def _accept(self, sol: MPCSolution | None, safe: float, floor: float, u_max: float) -> float:
        """The input to send from a solve (``safe`` if it failed); shifts the warm start."""
        self.last_solution = sol
        if sol is None or not sol.success or not np.all(np.isfinite(sol.u)):
            self._failures += 1
            self._warm = None
            self._lam_g[:], self._lam_x[:] = 0.0, 0.0
            return safe
        # Shift for the next solve: drop the first input, repeat the last (primal and dual).
        self._warm = np.concatenate([sol.u[1:], sol.u[-1:]])
        self._lam_g = np.concatenate([sol.lam_g[3:], sol.lam_g[-3:]])
        self._lam_x = np.concatenate([sol.lam_x[1:], sol.lam_x[-1:]])
        u = min(max(float(sol.u[0]), 0.0), u_max)
        self._progress_steps += bool(floor > 0.0 and u <= floor * (1.0 + 1e-9))
        return u

    def _timed_solve(self, model: MPCSolver, state: np.ndarray, safe: float, floor: float) -> MPCSolution | None:
        """The solve from the warm start (or the safe speed), timed; None if CasADi raised."""
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            sol = model.solve(state, self._initial_guess(safe), self._lam_g, self._lam_x, floor)
        except RuntimeError as exc:  # CasADi reports a failed evaluation or solver as RuntimeError
            warnings.warn(f"MPC solve failed ({exc}); using the safe speed", stacklevel=3)
            return None
        self._solve_ms.append(1e3 * (time.perf_counter() - t0))
        self._solve_cpu_ms.append(1e3 * (time.thread_time() - c0))
        self._iterations.append(sol.iterations)
        self._exact_hessian_solves += sol.exact_hessian
        return sol

    def _initial_guess(self, safe: float) -> np.ndarray:
        if self._warm is not None:
            return self._warm
        return np.full(self.n_inputs, max(safe, 0.0))

    def solve(self, pose, s: float, u0=None) -> MPCSolution:
        """Solve the NLP once, without touching the warm start or the statistics.

        Args:
            pose: (x, y, theta) in m, m, rad.
            s: the virtual vehicle's arc length in m.
            u0: initial guess (N,) in m/s; None starts from u_ref.

        Returns:
            The solution (inputs, cost, iterations, success, multipliers).
        """
        model = self.model
        N = self.horizon
        guess = np.full(N, self.u_ref) if u0 is None else np.asarray(u0, dtype=float).ravel()
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        return model.solve(state, guess, np.zeros(3 * N), np.zeros(N))

    def predict(self, pose, s: float, u_sequence) -> dict[str, np.ndarray]:
        """The model's prediction for inputs ``u_sequence`` (N,) in m/s from (pose, s).

        Args:
            pose: (x, y, theta) in m, m, rad.
            s: the virtual vehicle's arc length in m.
            u_sequence: N inputs u_R in m/s.

        Returns:
            ``states`` (N+1, 4) = (x, y, theta, s), ``errors`` (N+1, 3) = (x_e, y_e, theta_e)
            and ``wheel_speeds`` (N, 3), the commanded wheel speeds in m/s.

        Raises:
            ValueError: if ``u_sequence`` does not have N entries.
        """
        u = np.asarray(u_sequence, dtype=float).ravel()
        if u.shape != (self.horizon,):
            raise ValueError(f"u_sequence must have the horizon's length {self.horizon}, got shape {u.shape}")
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        states, errors, wheels = self.model.rollout(u, state)
        return {"states": np.array(states).T, "errors": np.array(errors).T, "wheel_speeds": np.array(wheels).T}

    @property
    def solve_times_ms(self) -> np.ndarray:
        """This episode's solve times in ms, one per step (model building excluded)."""
        return np.array(self._solve_ms, dtype=float)

    def stats(self) -> dict[str, float]:
        """Episode statistics since the last :meth:`reset`.

        Returns:
            Solve times in ms (wall-clock median, p99, max, mean, and the median and p99 of
            the thread's CPU time, which leave out time lost to other processes; NaN before the
            first solve), mean and
            largest SQP iterations, ``failures`` (steps answered with the safe speed),
            ``exact_hessian_solves`` (solves where Gauss-Newton converged slowly and the SQP
            took the exact Hessian, :meth:`agents.sqp.MPCSolver.solve`),
            ``progress_bound_steps`` (steps whose input sat on the progress bound: the horizon
            alone would have gone slower, or stopped) and ``steps``.
        """
        t = np.asarray(self._solve_ms, dtype=float)
        cpu = np.asarray(self._solve_cpu_ms, dtype=float)
        it = np.asarray(self._iterations, dtype=float)
        nan = float("nan")
        return {
            "solve_ms_median": float(np.median(t)) if t.size else nan,
            "solve_ms_p99": float(np.percentile(t, 99)) if t.size else nan,
            "solve_ms_max": float(np.max(t)) if t.size else nan,
            "solve_ms_mean": float(np.mean(t)) if t.size else nan,
            "solve_cpu_ms_median": float(np.median(cpu)) if cpu.size else nan,
            "solve_cpu_ms_p99": float(np.percentile(cpu, 99)) if cpu.size else nan,
            "iterations_mean": float(np.mean(it)) if it.size else nan,
            "iterations_max": float(np.max(it)) if it.size else nan,
            "failures": int(self._failures),
            "exact_hessian_solves": int(self._exact_hessian_solves),
            "progress_bound_steps": int(self._progress_steps),
            "steps": int(self._steps),
        }

    def with_settings(self, **changes) -> MPCAgent:
        """A new agent for the same env with some settings changed.

        Args:
            **changes: :class:`MPCSettings` fields and their new values.
        """
        return MPCAgent(self._env, replace(self.settings, **changes))
