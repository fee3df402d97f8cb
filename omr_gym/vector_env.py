"""A native batched ``OMRPathFollow-v0``: N robots stepped at once in NumPy.

:class:`OMRPathFollowVectorEnv` is the env's ``vector_entry_point``::

    import gymnasium as gym
    import omr_gym
    envs = gym.make_vec("OMRPathFollow-v0", num_envs=256, vectorization_mode="vector_entry_point")

It calls the same functions as the single env (:func:`omr_gym.scenarios.initial_state`,
:func:`omr_gym.observation.observe`, :func:`omr_gym.cost.stage_cost`,
:func:`omr_gym.closed_loop.episode_end`, the :mod:`omr_gym.info` builders,
:func:`omr_gym.dynamics.evaluate_law` and :func:`~omr_gym.dynamics.advance`,
:func:`omr_gym.saturation.saturate`), on arrays of shape
(N,) instead of floats, so sub-env i seeded with ``seed + i`` follows
``gym.make("OMRPathFollow-v0", ...).reset(seed=seed + i)`` step for step (to rounding, 1e-12
in the tests).

Autoreset (``autoreset_mode``, also in ``metadata["autoreset_mode"]``), Gymnasium's two modes:

- ``"next-step"`` (default, Gymnasium's default and what its vector wrappers such as
  ``NormalizeObservation`` need): when sub-env i ends (terminated, or truncated by the time
  limit of ``max_episode_steps`` steps, 1200 by default), the step returns its last
  observation; the *next* ``step`` resets it, ignoring its action, with reward 0 and
  neither flag set, and returns the first observation of its new episode with the reset's
  info keys.
- ``"same-step"`` (what Stable-Baselines3 needs; :class:`omr_gym.sb3.SB3VecEnv` switches
  to it): the step that ends sub-env i also resets it: the returned observation is the
  first one of its next episode, ``infos["final_obs"][i]`` is the last observation of the
  finished one and ``infos["final_info"]`` holds that step's info (each key masked by
  ``"_" + key``, Gymnasium's convention).  No action is wasted on a reset step.

Both are checked in lockstep against Gymnasium's ``SyncVectorEnv`` in the same mode
(tests/test_autoreset.py).  This module imports neither SB3 nor torch.

Info keys are those of the single env, stacked: ``(N,)`` arrays for scalars and ``(N, 3)``
for ``pose``, ``tracking_errors``, ``wheel_speeds_*`` and ``body_velocity``.  The per-step
keys (``saturated``, ``cost_tracking``, ...) of an env that was just reset are masked out at
the top level (they are in ``final_info``); ``"path"`` (an object array of ``Path``) is
given for the envs that were reset.

Paths: ``path`` is one path spec for every sub-env (as in the single env), or ``paths`` a
sequence of N specs, one per sub-env (for mixtures of paths).  With ``"random"`` each
sub-env draws its own curve from its own generator at every reset, like the single env.
The law is evaluated once per distinct ``Path`` object, on all the sub-envs that share it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from omr_gym.backend import NUMPY
from omr_gym.closed_loop import (
    STANDSTILL_STEPS,
    draw_path,
    episode_end,
    make_env_path,
    path_choices,
    warn_standstill,
)
from omr_gym.config import ActionScale, EnvConfig, Observation, make_config
from omr_gym.control_law import LawOutput, max_feasible_speed, tracking_errors
from omr_gym.cost import SATURATION_TOLERANCE, stage_cost
from omr_gym.dynamics import Advance, LawEvaluation, advance, evaluate_law
from omr_gym.info import STATE_KEYS, STEP_KEYS, TRUTH_KEY, state_info, step_info, truth_info
from omr_gym.observation import action_space, observation_space, observe, speed_from_action
from omr_gym.paths import Path, PathFrame
from omr_gym.perturbation import (
    NOISE_BLOCK,
    Wheels,
    draw_episode,
    lag_factors,
    measure,
    model_wheels,
    over_limit,
    plant_advance,
)
from omr_gym.saturation import Saturation, saturate
from omr_gym.scenarios import check_arc_length, check_reset_options, initial_state
from omr_gym.validation import non_negative_int, positive_int

__all__ = ["OMRPathFollowVectorEnv"]

#: Sub-env groups sharing one Path object: (path, indices or a slice over all).
Groups = list[tuple[Path, Any]]


class OMRPathFollowVectorEnv(VectorEnv):
    """N copies of ``OMRPathFollow-v0`` stepped together (see the module docstring).

    Args:
        num_envs: number of sub-envs N.
        path: one path spec for all sub-envs (``"eight"``, ``"circle"``, ``"line"``,
            ``"random"``, a ``Path`` or waypoints), as in the single env.
        theta_d: the desired orientation, as in the single env.
        max_episode_steps: time limit in steps (truncation), 1200 = 60 s by default.
        paths: alternatively N path specs, sub-env i gets ``paths[i]``.
        render_mode: must be None (render a single env instead).
        **config: every other keyword argument is the single env's, a field of
            :class:`omr_gym.config.EnvConfig` (``saturation``, ``observation``, ``u_ref``,
            ``wheel_penalty``, ...), with the same defaults and validation.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        path: Any = "eight",
        theta_d: Any = None,
        max_episode_steps: int = 1200,
        paths: Sequence[Any] | None = None,
        render_mode: str | None = None,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        **config: Any,
    ) -> None:
        n = positive_int("num_envs", num_envs)
        self.autoreset_mode = _autoreset_mode(autoreset_mode)
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode}
        self.max_episode_steps = positive_int("max_episode_steps", max_episode_steps)
        if render_mode is not None:
            raise ValueError(
                f"the batched env does not render (render_mode={render_mode!r}); render a single env instead"
            )
        self.num_envs = n
        self.render_mode = None
        self.config: EnvConfig = make_config(**config)
        self._theta_d = theta_d
        self.paths: list[Path] = self._build_paths([path] * n if paths is None else list(paths))
        self._regroup()

        self.single_observation_space = observation_space(self.config)
        self.single_action_space = action_space(self.config)
        self.observation_space = batch_space(self.single_observation_space, n)
        self.action_space = batch_space(self.single_action_space, n)
        self._low = self.single_observation_space.low.astype(float)
        self._high = self.single_observation_space.high.astype(float)

        #: The sub-envs' random generators (seeded by ``reset(seed=...)``).
        self.rngs: list[np.random.Generator | None] = [None] * n
        self._x, self._y, self._theta, self._s = (np.zeros(n) for _ in range(4))
        self._steps = np.zeros(n, dtype=np.int64)
        self._ev = _empty_evaluation(n)
        self._u_feasible = np.zeros(n)
        self._off_path = np.zeros(n, dtype=bool)
        self._path_end = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), dtype=np.float32)
        self._all = np.ones(n, dtype=bool)
        self._all.setflags(write=False)
        self._started = False
        self._standstill = np.zeros(n, dtype=np.int64)  # consecutive steps at u_R = 0
        self._autoreset = np.zeros(n, dtype=bool)  # next-step mode: sub-envs to reset at the next step
        self._init_plant(n)

    # ------------------------------------------------------------------ helpers
    def _build_paths(self, specs: list[Any]) -> list[Path]:
        """One Path per sub-env; equal specs share one Path object (the law is evaluated once per object)."""
        if len(specs) != self.num_envs:
            raise ValueError(f"paths must give one spec per sub-env ({self.num_envs}), got {len(specs)}")
        self._choices = [path_choices(p, self._theta_d) for p in specs]  # None unless a list of names
        chosen = [c is not None for c in self._choices]
        self._random = np.array([isinstance(p, str) and p == "random" for p in specs]) | chosen
        built: dict[Any, Path] = {}
        out = []
        for spec, choices in zip(specs, self._choices, strict=True):
            key = spec if isinstance(spec, str) else id(spec)
            if key not in built:
                built[key] = (
                    make_env_path(spec, self._theta_d, 0)
                    if choices is None
                    else draw_path(choices, self._theta_d, np.random.default_rng(0))
                )
            out.append(built[key])
        return out

    def _init_plant(self, n: int) -> None:
        """The perturbed plant's per-sub-env state (docs/robustness.md); unused when nominal."""
        plant = self.config.plant
        self._plant = None if plant.nominal else plant
        self._lag = lag_factors(plant, self.config.dt)
        self._in_flight = np.zeros((n, plant.delay_steps))  # commands chosen, not yet acting, m/s
        self._traction = np.ones((3, n))
        self._limit_ratio = np.ones(n)
        self._wheel_distance = np.full(n, self.config.robot.wheel_distance)
        self._motor = np.zeros((3, n))
        self._noise = np.zeros((n, NOISE_BLOCK, 3))
        self._noise_at = np.zeros(n, dtype=np.int64)
        self._measured = np.zeros((3, n))  # measured (x, y, theta)
        self._true_errors = np.zeros((3, n))
        # The truth's per-step fields (applied, motor, effective, body: (N, 3); saturated: (N,)).
        self._truth_step: dict[str, np.ndarray] = {k: np.zeros((n, 3)) for k in _TRUTH_WHEELS}
        self._truth_step["saturated"] = np.zeros(n, dtype=bool)

    def _reset_plant(self, i: int, rng: np.random.Generator) -> None:
        """Sub-env i's plant for a new episode, drawn as the single env draws it; at rest."""
        assert self._plant is not None
        draw = draw_episode(self._plant, self.config.robot, rng)
        self._traction[:, i] = draw.traction
        self._limit_ratio[i], self._wheel_distance[i] = draw.limit_ratio, draw.wheel_distance
        self._noise[i] = rng.standard_normal((NOISE_BLOCK, 3))
        self._noise_at[i] = 0
        self._in_flight[i] = 0.0
        self._motor[:, i] = 0.0

    def _measure(self, indices: np.ndarray) -> None:
        """Measured poses of the sub-envs ``indices``: one noise row each, a new block when used up."""
        assert self._plant is not None
        rows = self._noise[indices, self._noise_at[indices]].T
        self._measured[:, indices] = measure(
            self._x[indices], self._y[indices], self._theta[indices], rows, self._plant
        )
        self._noise_at[indices] += 1
        for i in indices[self._noise_at[indices] == NOISE_BLOCK]:
            rng = self.rngs[i]
            assert rng is not None
            self._noise[i], self._noise_at[i] = rng.standard_normal((NOISE_BLOCK, 3)), 0

    def _regroup(self) -> None:
        """Sub-env indices per distinct Path object (a slice when one path serves all)."""
        groups = self._subgroups(np.arange(self.num_envs))
        self._groups: Groups = [(self.paths[0], slice(None))] if len(groups) == 1 else groups

    def _subgroups(self, indices: np.ndarray) -> Groups:
        groups: dict[int, tuple[Path, list[int]]] = {}
        for i in indices:
            p = self.paths[i]
            groups.setdefault(id(p), (p, []))[1].append(int(i))
        return [(p, np.array(idx)) for p, idx in groups.values()]

    def _evaluate(self, groups: Groups) -> None:
        """Law, feasible speed, observation and episode end at the current state."""
        cfg = self.config
        if self._plant is not None:
            self._evaluate_measured(groups)
            return
        for path, idx in groups:
            x, y, theta, s = self._x[idx], self._y[idx], self._theta[idx], self._s[idx]
            ev = evaluate_law(x, y, theta, s, path, cfg.robot, cfg.gains)
            u_feasible = max_feasible_speed(ev.law, cfg.robot.q_max)
            for dst, src in zip(_fields(self._ev), _fields(ev), strict=True):
                dst[idx] = src
            self._u_feasible[idx] = u_feasible
            self._obs[idx] = observe(cfg, path, ev, theta, s, u_feasible, self._low, self._high)
            self._off_path[idx], self._path_end[idx] = episode_end(cfg, path, ev, s)

    def _evaluate_measured(self, groups: Groups) -> None:
        """The perturbed :meth:`_evaluate`: the law at the measured pose, the true errors kept."""
        cfg = self.config
        for path, idx in groups:
            mx, my, mth = self._measured[0, idx], self._measured[1, idx], self._measured[2, idx]
            s = self._s[idx]
            ev = evaluate_law(mx, my, mth, s, path, cfg.robot, cfg.gains)
            errors = tracking_errors(self._x[idx], self._y[idx], self._theta[idx], ev.frame)
            u_feasible = max_feasible_speed(ev.law, cfg.robot.q_max)
            for dst, src in zip(_fields(self._ev), _fields(ev), strict=True):
                dst[idx] = src
            self._true_errors[:, idx] = errors
            self._u_feasible[idx] = u_feasible
            history = self._in_flight[idx] if cfg.observation is Observation.EXTENDED_HISTORY else None
            self._obs[idx] = observe(cfg, path, ev, mth, s, u_feasible, self._low, self._high, NUMPY, history)
            true_ev = ev._replace(x_e=errors[0], y_e=errors[1], theta_e=errors[2])
            self._off_path[idx], self._path_end[idx] = episode_end(cfg, path, true_ev, s)

    def _reset_envs(self, indices: np.ndarray, options: dict[str, Any]) -> None:
        for i in indices:
            rng = self.rngs[i]
            if rng is None:
                rng = self.rngs[i] = seeding.np_random()[0]
            choices = self._choices[i]
            if choices is not None:
                self.paths[i] = draw_path(choices, self._theta_d, rng)
            elif self._random[i]:
                self.paths[i] = make_env_path("random", self._theta_d, rng)
            self._x[i], self._y[i], self._theta[i], self._s[i] = initial_state(self.paths[i], rng, options)
            self._steps[i] = 0
            if self._plant is not None:
                self._reset_plant(i, rng)
        if self._random[indices].any():
            self._regroup()
        self._truth_at_rest(indices)
        if self._plant is not None:
            self._measure(indices)
        everything = len(indices) == self.num_envs
        self._evaluate(self._groups if everything else self._subgroups(indices))

    def _truth_at_rest(self, indices: np.ndarray) -> None:
        """The truth's per-step fields of sub-envs just reset (copies: the last infos keep theirs)."""
        for key, value in self._truth_step.items():
            value = self._truth_step[key] = value.copy()
            value[indices] = False if value.dtype == bool else 0.0

    def _state_info(self) -> dict[str, Any]:
        if self._plant is not None:
            return self._measured_state_info()
        info = state_info(self._x, self._y, self._theta, self._s.copy(), self._ev, self._u_feasible.copy(), NUMPY)
        robot = self.config.robot
        applied = self._truth_step["wheel_speeds_applied"]
        info[TRUTH_KEY] = truth_info(
            NUMPY,
            pose=info["pose"],
            tracking_errors=info["tracking_errors"],
            q_max=robot.q_max,
            wheel_distance=robot.wheel_distance,
            traction=1.0,
            wheel_speeds_applied=applied,
            wheel_speeds_motor=applied,
            wheel_speeds_effective=applied,
            body_velocity=self._truth_step["body_velocity"],
            saturated=self._truth_step["saturated"],
        )
        return info

    def _measured_state_info(self) -> dict[str, Any]:
        """The state keys at the measured poses, and the truth (perturbed plant)."""
        mx, my, mth = self._measured
        info = state_info(mx, my, mth, self._s.copy(), self._ev, self._u_feasible.copy(), NUMPY)
        info[TRUTH_KEY] = truth_info(
            NUMPY,
            pose=np.stack([self._x, self._y, self._theta], axis=-1),
            tracking_errors=self._true_errors.T,
            q_max=self._limit_ratio * self.config.robot.q_max,
            wheel_distance=self._wheel_distance,
            traction=self._traction.T,
            **self._truth_step,
        )
        return info

    def _saturate(self, q: np.ndarray) -> np.ndarray:
        cfg = self.config
        return saturate(q, cfg.saturation, cfg.robot, cfg.priority_share)

    def _check_actions(self, actions: Any) -> np.ndarray:
        try:
            a = np.asarray(actions)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numbers (u_R in m/s), got {actions!r}") from None
        if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number) or a.dtype.kind == "c":
            raise ValueError(f"actions must be real numbers (u_R in m/s), got dtype {a.dtype}")
        if a.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise ValueError(f"actions must have shape ({self.num_envs}, 1) or ({self.num_envs},), got {a.shape}")
        a = a.reshape(self.num_envs).astype(float)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be finite, got {a[~np.isfinite(a)][:3]!r}")
        if self.config.action_scale is ActionScale.UNIT:
            return speed_from_action(self.config, np.minimum(np.maximum(a, -1.0), 1.0))
        u_R = np.minimum(np.maximum(a, 0.0), self.config.u_max)
        self._standstill = np.where(u_R == 0.0, self._standstill + 1, 0)
        if np.any(self._standstill == STANDSTILL_STEPS):
            warn_standstill()
        return u_R

    def _seeds(self, seed: int | Sequence[int | None] | None) -> list[int | None]:
        n = self.num_envs
        if seed is None:
            return [None] * n
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)):
            return [int(seed) + i for i in range(n)]
        if isinstance(seed, (str, bytes, bool)) or not isinstance(seed, Sequence | np.ndarray):
            raise ValueError(f"seed must be an int, None or one seed per sub-env ({n}), got {seed!r}")
        seeds = list(seed)
        if len(seeds) != n:
            raise ValueError(f"seed must be an int or one seed per sub-env ({n}), got {len(seeds)}")
        return [None if s is None else non_negative_int("seed", s) for s in seeds]

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | Sequence[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the sub-envs.

        Args:
            seed: an int (sub-env i gets ``seed + i``) or one seed per sub-env; re-seeds
                their generators.
            options: the single env's reset options, applied to every sub-env, plus
                ``"reset_mask"`` (N bools) to reset only some of them.

        Returns:
            The observations (N, n) and the infos (the state keys and ``"path"``).
        """
        n = self.num_envs
        options = {} if options is None else dict(options)
        mask = options.pop("reset_mask", None)
        mask = self._all if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
        if not self._started and not mask.all():
            raise ValueError("the first reset() must reset every sub-env (no reset_mask)")
        options = check_reset_options(options)
        for i in np.flatnonzero(mask):
            check_arc_length(options, self.paths[i])
        seeds = self._seeds(seed)
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self.rngs[i] = seeding.np_random(seeds[i])[0]
        self._reset_envs(np.flatnonzero(mask), options)
        self._autoreset[mask] = False
        self._started = True
        infos: dict[str, Any] = self._state_info()
        infos["path"] = np.empty(n, dtype=object)
        infos["path"][:] = self.paths
        infos = {**infos, **{"_" + k: mask for k in infos}}
        return self._obs.copy(), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its u_R (m/s); finished sub-envs are reset in the same call."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u_R = self._check_actions(actions)
        if self._plant is not None:
            rewards, step_keys = self._perturbed_step(u_R)
            return self._finish_step(rewards, step_keys)
        cfg, ev = self.config, self._ev
        cost = stage_cost(cfg, ev, u_R)
        # Every strategy returns feasible wheel speeds unchanged, bit for bit, so saturating
        # all sub-envs applies the same speeds as the single env's "only when over q_max".
        sat = None if cfg.saturation is Saturation.NONE else self._saturate
        moved = advance(self._x, self._y, self._theta, self._s, u_R, ev.law, cfg.robot, cfg.dt, cfg.integrator, sat)
        rewards = -(cost.tracking + cost.speed + cost.wheel)
        self._x, self._y, self._theta, self._s = moved.x, moved.y, moved.theta, moved.s
        self._steps += 1
        step_keys = step_info(u_R, ev, moved, cost)  # before the law is re-evaluated in place
        self._truth_step = {
            "wheel_speeds_applied": step_keys["wheel_speeds_applied"],
            "body_velocity": step_keys["body_velocity"],
            "saturated": cost.saturated,
        }
        self._evaluate(self._groups)
        return self._finish_step(rewards, step_keys)

    def _perturbed_step(self, u_R: np.ndarray) -> tuple[np.ndarray, dict[str, Any]]:
        """Move every sub-env's perturbed plant one step (docs/robustness.md); rewards and step keys."""
        assert self._plant is not None
        cfg, ev = self.config, self._ev
        u_act = u_R
        if self._plant.delay_steps:
            u_act = self._in_flight[:, 0].copy()
            self._in_flight[:, :-1] = self._in_flight[:, 1:]
            self._in_flight[:, -1] = u_R
        e = self._true_errors
        cost = stage_cost(cfg, ev._replace(x_e=e[0], y_e=e[1], theta_e=e[2]), u_act)  # true errors
        sat = None if cfg.saturation is Saturation.NONE else self._saturate
        t, m = self._traction, self._motor
        wheels = Wheels((m[0], m[1], m[2]), self._lag, self._limit_ratio, (t[0], t[1], t[2]), self._wheel_distance)
        state = (self._x, self._y, self._theta, self._s)
        moved = plant_advance(*state, u_act, ev.law, cfg.robot, cfg.dt, cfg.integrator, wheels, sat)
        self._motor = np.stack(np.broadcast_arrays(*moved.motor))
        applied, body = model_wheels(moved.commanded, cfg.robot, sat)
        step_keys = step_info(u_act, ev, Advance(*state, moved.commanded, applied, body), cost)
        step_keys["action"] = u_R
        self._truth_step = {
            k: np.stack(np.broadcast_arrays(*getattr(moved, f)), axis=-1) for k, f in _TRUTH_WHEELS.items()
        }
        q_true = self._limit_ratio * cfg.robot.q_max
        self._truth_step["saturated"] = over_limit(moved.commanded, q_true, SATURATION_TOLERANCE)
        self._x, self._y, self._theta, self._s = moved.x, moved.y, moved.theta, moved.s
        self._steps += 1
        skip = self._autoreset if self.autoreset_mode is AutoresetMode.NEXT_STEP else ~self._all
        self._measure(np.flatnonzero(~skip))  # sub-envs reset at this step draw at their reset
        self._evaluate(self._groups)
        return -cost.total, step_keys

    def _finish_step(
        self, rewards: np.ndarray, step_keys: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Episode ends, infos and autoreset after the sub-envs moved (both plants)."""
        terminated = self._off_path | self._path_end
        truncated = self._steps >= self.max_episode_steps
        step_keys.update(off_path=self._off_path.copy(), path_end=self._path_end.copy())
        step_keys.update(self._state_info())
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            return self._next_step_reset(rewards, terminated, truncated, step_keys)
        done = terminated | truncated
        if not done.any():
            infos = {**step_keys, **{"_" + k: self._all for k in step_keys}}
            return self._obs.copy(), rewards, terminated, truncated, infos
        return self._same_step_reset(done, rewards, terminated, truncated, step_keys)

    def _next_step_reset(
        self, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray, step_keys: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Next-step autoreset: the sub-envs that ended at the last step are reset now.

        Their action is ignored, their reward is 0 and they are neither terminated nor
        truncated; their info holds the reset's keys (the state keys and ``"path"``), as in
        Gymnasium's ``SyncVectorEnv`` with ``AutoresetMode.NEXT_STEP``.
        """
        resetting = self._autoreset.copy()
        if not resetting.any():
            self._autoreset = terminated | truncated
            infos = {**step_keys, **{"_" + k: self._all for k in step_keys}}
            return self._obs.copy(), rewards, terminated, truncated, infos
        self._reset_envs(np.flatnonzero(resetting), {})
        rewards[resetting] = 0.0
        terminated[resetting] = False
        truncated[resetting] = False
        running = ~resetting
        infos = _masked({k: step_keys[k] for k in STEP_KEYS}, running)
        infos.update(self._state_info())
        infos.update({"_" + k: self._all for k in STATE_KEYS})
        paths = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(resetting):
            paths[i] = self.paths[i]
        infos.update(path=paths, _path=resetting)
        self._autoreset = terminated | truncated
        return self._obs.copy(), rewards, terminated, truncated, infos

    def _same_step_reset(
        self,
        done: np.ndarray,
        rewards: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        step_keys: dict[str, Any],
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Same-step autoreset: the finished sub-envs are reset in this call (module docstring)."""
        final_obs = self._obs.copy()
        self._reset_envs(np.flatnonzero(done), {})
        running = ~done
        infos = _masked({k: step_keys[k] for k in STEP_KEYS}, running)
        infos.update(self._state_info())
        infos.update({"_" + k: self._all for k in STATE_KEYS})
        paths = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):
            paths[i] = self.paths[i]
        infos.update(path=paths, _path=done)
        infos.update(
            final_obs=final_obs,
            _final_obs=done,
            final_info={**step_keys, **{"_" + k: done for k in step_keys}},
            _final_info=done,
        )
        return self._obs.copy(), rewards, terminated, truncated, infos

    @property
    def started(self) -> bool:
        """Whether ``reset()`` has been called."""
        return self._started

    def set_autoreset_mode(self, mode: str | AutoresetMode) -> None:
        """Choose next-step or same-step autoreset before the first ``reset()``."""
        if self._started:
            raise RuntimeError("the autoreset mode can only be changed before the first reset()")
        self.autoreset_mode = _autoreset_mode(mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}

    @property
    def state(self) -> np.ndarray:
        """(N, 4) array of (x, y, theta, s): poses in m, m, rad and the virtual vehicles' arc lengths."""
        return np.stack([self._x, self._y, self._theta, self._s], axis=-1)

    @property
    def max_feasible_speed(self) -> np.ndarray:
        """(N,) largest u_R in m/s keeping every commanded wheel within q_max (``info``'s key)."""
        return self._u_feasible.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in each sub-env's current episode."""
        return self._steps.copy()


#: The truth's per-step wheel fields and the :class:`~omr_gym.perturbation.PlantAdvance` fields they come from.
_TRUTH_WHEELS = {
    "wheel_speeds_applied": "applied",
    "wheel_speeds_motor": "motor",
    "wheel_speeds_effective": "effective",
    "body_velocity": "body",
}


def _masked(values: dict[str, Any], mask: np.ndarray) -> dict[str, Any]:
    """``values`` with Gymnasium's ``"_" + key`` masks; nothing when no sub-env has them."""
    if not mask.any():
        return {}
    return {**values, **{"_" + k: mask for k in values}}


def _autoreset_mode(mode: str | AutoresetMode) -> AutoresetMode:
    """Gymnasium's ``AutoresetMode`` (NEXT_STEP or SAME_STEP) from a member or its name."""
    if isinstance(mode, AutoresetMode) and mode in _AUTORESET_MODES.values():
        return mode
    key = mode.lower().replace("-", "").replace("_", "") if isinstance(mode, str) else None
    if key not in _AUTORESET_MODES:
        raise ValueError(
            f"unknown autoreset_mode {mode!r}; valid choices: 'next-step' (Gymnasium's default, what its "
            "vector wrappers need) and 'same-step' (what SB3 needs), or AutoresetMode.NEXT_STEP / SAME_STEP"
        )
    return _AUTORESET_MODES[key]


_AUTORESET_MODES = {"nextstep": AutoresetMode.NEXT_STEP, "samestep": AutoresetMode.SAME_STEP}


def _fields(ev: LawEvaluation) -> tuple[Any, ...]:
    return (*ev.frame, ev.x_e, ev.y_e, ev.theta_e, *ev.law)


def _empty_evaluation(n: int) -> LawEvaluation:
    frame = PathFrame(*(np.zeros(n) for _ in PathFrame._fields))
    law = LawOutput(*(np.zeros(n) for _ in LawOutput._fields))
    return LawEvaluation(frame, np.zeros(n), np.zeros(n), np.zeros(n), law)
