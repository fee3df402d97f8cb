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
in the tests).  On the paper's robots it runs them compiled for its N sub-envs
(:mod:`omr_gym.batched_kernel`: the same NumPy operations written out in one function, so
the same arrays bit for bit): the step always, the law where one path serves every sub-env.

Autoreset (``autoreset_mode``, also in ``metadata["autoreset_mode"]``), Gymnasium's three modes:

- ``"next-step"`` (default, Gymnasium's default and what its vector wrappers such as
  ``NormalizeObservation`` need): when sub-env i ends (terminated, or truncated by the time
  limit of ``max_episode_steps`` steps, 1200 by default), the step returns its last
  observation; the *next* ``step`` resets it, ignoring its action, with reward 0 and
  neither flag set, and returns the first observation of its new episode with the reset's
  info keys.
- ``"same-step"`` (what Stable-Baselines3 needs; :class:`omr_gym.sb3.SB3VecEnv` switches
  to it): the step that ends sub-env i also resets it: the returned observation is the
  first one of its next episode, ``infos["final_obs"][i]`` is the last observation of the
  finished one (an object array, None for the others) and ``infos["final_info"]`` holds
  that step's info (each key masked by ``"_" + key``, Gymnasium's convention).  No action
  is wasted on a reset step.
- ``"disabled"``: no sub-env is reset by ``step``; the caller resets the finished ones with
  ``reset(options={"reset_mask": mask})`` before the next step, and stepping a sub-env that
  ended raises ``RuntimeError`` (Gymnasium's ``SyncVectorEnv`` asserts the same).

All three are checked in lockstep against Gymnasium's ``SyncVectorEnv`` in the same mode
(tests/test_autoreset.py).  This module imports neither SB3 nor torch.

Info keys are those of the single env, stacked: ``(N,)`` arrays for scalars and ``(N, 3)``
for ``pose``, ``tracking_errors``, ``wheel_speeds_*`` and ``body_velocity``;
``info["truth"]`` is a dict of such arrays with their masks.  The per-step keys
(``saturated``, ``cost_tracking``, ...) of an env that was just reset are masked out at the
top level (in same-step mode they are in ``final_info``); ``"path"`` (an object array of
``Path``) is given for the envs that were reset.  A masked-out slot holds what Gymnasium's
``SyncVectorEnv`` holds there: 0 (False) in numeric arrays, None in object arrays.

Paths: ``path`` is one path spec for every sub-env (as in the single env), or ``paths`` a
sequence of N specs, one per sub-env (for mixtures of paths).  With ``"random"`` each
sub-env draws its own curve from its own generator at every reset, like the single env.
The law is evaluated once per distinct ``Path`` object, on all the sub-envs that share it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from omr_gym.backend import NUMPY
from omr_gym.batched_kernel import batched_law, batched_step
from omr_gym.closed_loop import draw_path, episode_end, make_env_path, path_choices, standstill_steps
from omr_gym.config import ActionScale, EnvConfig, Observation, make_config
from omr_gym.control_law import LawOutput, max_feasible_speed, tracking_errors
from omr_gym.cost import StageCost, over_limit, stage_cost
from omr_gym.dynamics import Drive, LawEvaluation, State, advance, drive_wheels, evaluate_law, ideal_drive
from omr_gym.info import STATE_KEYS, STEP_KEYS, TRUTH_KEY, state_info, step_info, truth_info
from omr_gym.kernel import Untraceable
from omr_gym.observation import action_space, observation_space, observe, speed_from_action
from omr_gym.paths import Path, PathFrame
from omr_gym.perturbation import PlantState, measure
from omr_gym.saturation import saturation_function
from omr_gym.scenarios import check_arc_length, check_reset_options, initial_state
from omr_gym.validation import boolean_mask, non_negative_int, positive_int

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
        self._ev_shared = False  # whether self._ev's arrays are an evaluation's own (copy before writing)
        self._u_feasible = np.zeros(n)
        self._off_path = np.zeros(n, dtype=bool)
        self._path_end = np.zeros(n, dtype=bool)
        self._obs = np.zeros((n, self.single_observation_space.shape[0]), dtype=np.float32)
        self._all = np.ones(n, dtype=bool)
        self._all.setflags(write=False)
        self._all_masks = {"_" + k: self._all for k in (*STATE_KEYS, *STEP_KEYS)}
        self._started = False
        self._given = False  # whether the arrays _own_outputs copies went out in an observation or info
        self._standstill = np.zeros(n, dtype=np.int64)  # consecutive steps at a standstill
        self._autoreset = np.zeros(n, dtype=bool)  # next-step mode: sub-envs to reset at the next step
        cfg = self.config
        self._saturation = saturation_function(cfg.saturation, cfg.robot, cfg.priority_share)  # bound once
        # The robots: the paper's (the identity case of every perturbation stage), or perturbed
        # ones, whose draws, commands in flight and pose noise PlantState keeps (docs/robustness.md).
        self._plant = None if cfg.plant.nominal else PlantState(cfg.plant, cfg.robot, cfg.dt, n)
        self._history = cfg.observation is Observation.EXTENDED_HISTORY and self._plant is not None
        self._motor = np.zeros((3, n))  # the motors' wheel speeds (a perturbed robot with a lag)
        self._measured = np.zeros((3, n))  # the measured (x, y, theta) of a perturbed robot
        self._true_errors = np.zeros((3, n))  # its true (x_e, y_e, theta_e)
        # The truth's per-step fields (applied, motor, effective, body: (N, 3); saturated: (N,)).
        self._truth_step: dict[str, np.ndarray] = {k: np.zeros((n, 3)) for k in _TRUTH_WHEELS}
        self._truth_step["saturated"] = np.zeros(n, dtype=bool)
        # The action box as 0-d float64 arrays: the same clip, without a ufunc's conversion of a Python float per call.
        unit = cfg.action_scale is ActionScale.UNIT
        self._action_bounds = (np.array(-1.0 if unit else 0.0), np.array(1.0 if unit else cfg.u_max))
        self._q_max = np.array(cfg.robot.q_max)  # for q_max / peak, likewise
        self._ideal_drive = ideal_drive(cfg.robot)  # the paper's robot's wheels: the same every step
        self._nominal_truth = _constant_truth(cfg.robot.q_max, cfg.robot.wheel_distance, n)
        # The maths compiled for arrays of N (omr_gym.batched_kernel), on the paper's robot: the
        # step once, the law per path where one path serves every sub-env (not on "random",
        # whose every reset draws a new path).
        self._compiles_laws = self._plant is None and not any(
            r and c is None for r, c in zip(self._random, self._choices, strict=True)
        )
        self._batched_laws: dict[int, tuple[Path, Callable[[State], Any] | None]] = {}
        self._batched_step = self._compiled_step()

    def _compiled_step(self) -> Callable[..., Any] | None:
        """The paper's robots' step for N sub-envs, compiled; None for a perturbed robot or if it does not trace."""
        if self._plant is not None:
            return None
        zeros = np.zeros(self.num_envs)
        try:
            return batched_step(
                self.config,
                self._saturation,
                State(zeros, zeros, zeros, zeros),
                zeros,
                _empty_evaluation(self.num_envs),
            )
        except Untraceable:
            return None

    def _compiled_law(self, path: Path) -> Callable[[State], Any] | None:
        """The law on ``path`` compiled for N sub-envs (once per path); None where it is not compiled."""
        if not self._compiles_laws:
            return None
        known = self._batched_laws.get(id(path))
        if known is None or known[0] is not path:
            try:
                law = batched_law(
                    self.config, path, self._low, self._high, State(self._x, self._y, self._theta, self._s)
                )
            except Untraceable:
                law = None
            known = self._batched_laws[id(path)] = (path, law)
        return known[1]

    def __getstate__(self) -> dict[str, Any]:
        """The env without its compiled code (code does not pickle); :meth:`__setstate__` compiles it again."""
        state = dict(self.__dict__)
        state["_batched_step"], state["_batched_laws"] = None, {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._batched_step = self._compiled_step()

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

    def _sense(self, indices: np.ndarray) -> None:
        """The measured poses of the sub-envs ``indices`` (a perturbed robot's noise; nothing on the paper's robot)."""
        plant = self._plant
        if plant is None:
            return
        rows = plant.noise(indices, self.rngs)
        self._measured[:, indices] = measure(
            self._x[indices], self._y[indices], self._theta[indices], rows, plant.settings
        )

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
        """The law at the measured state, the true errors, the feasible speed, the observation and the episode end."""
        cfg, plant = self.config, self._plant
        if len(groups) == 1 and isinstance(groups[0][1], slice):  # one path serves every sub-env
            law = self._compiled_law(groups[0][0])
            if law is not None:
                ev, self._u_feasible, self._obs, self._off_path, self._path_end = law(
                    State(self._x, self._y, self._theta, self._s)
                )
                self._store(slice(None), ev)
                return
        for path, idx in groups:
            whole = isinstance(idx, slice)  # every sub-env: the arrays themselves, and new ones kept whole
            if not whole:
                self._own_outputs()
            s = self._s if whole else self._s[idx]
            if plant is None:
                pose = (self._x, self._y, self._theta) if whole else (self._x[idx], self._y[idx], self._theta[idx])
            else:
                pose = self._measured[0, idx], self._measured[1, idx], self._measured[2, idx]
            ev = evaluate_law(State(*pose, s), path, cfg)
            true_ev = ev
            if plant is not None:
                errors = tracking_errors(self._x[idx], self._y[idx], self._theta[idx], ev.frame)
                self._true_errors[:, idx] = errors
                true_ev = ev._replace(x_e=errors[0], y_e=errors[1], theta_e=errors[2])
            u_feasible = max_feasible_speed(ev.law, self._q_max)
            self._store(idx, ev)
            history = plant.in_flight[idx] if self._history and plant is not None else None
            obs = observe(cfg, path, ev, pose[2], s, u_feasible, self._low, self._high, NUMPY, history)
            off_path, path_end = episode_end(cfg, path, true_ev, s)
            if whole:  # new arrays of the sub-envs' own (every one returned by a ufunc or astype)
                self._u_feasible, self._obs, self._off_path, self._path_end = u_feasible, obs, off_path, path_end
            else:
                self._u_feasible[idx], self._obs[idx] = u_feasible, obs
                self._off_path[idx], self._path_end[idx] = off_path, path_end

    def _own_outputs(self) -> None:
        """Copy the arrays last handed out before writing into them (observation, feasible speed, episode end).

        The step and reset return these arrays themselves (no copy per step); an observation or
        info already returned must not change when some sub-envs are reset later.
        """
        if self._given:
            self._obs, self._u_feasible = self._obs.copy(), self._u_feasible.copy()
            self._off_path, self._path_end = self._off_path.copy(), self._path_end.copy()
            self._given = False

    def _store(self, idx: Any, ev: LawEvaluation) -> None:
        """Keep an evaluation of the sub-envs ``idx``: taken whole when it covers every sub-env."""
        if isinstance(idx, slice):
            self._ev, self._ev_shared = ev, True
            return
        if self._ev_shared:  # the arrays are an evaluation's own: copy them before writing into them
            self._ev = _copied_evaluation(self._ev)
            self._ev_shared = False
        for dst, src in zip(_fields(self._ev), _fields(ev), strict=True):
            dst[idx] = src

    def _reset_envs(self, indices: np.ndarray, options: dict[str, Any]) -> None:
        plant = self._plant
        self._own_outputs()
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
            if plant is not None:  # after the start: a seed gives the same start under every preset
                plant.reset(i, rng)
                self._motor[:, i] = 0.0
        if self._random[indices].any():
            self._regroup()
        self._truth_at_rest(indices)
        self._sense(indices)
        everything = len(indices) == self.num_envs
        self._evaluate(self._groups if everything else self._subgroups(indices))

    def _truth_at_rest(self, indices: np.ndarray) -> None:
        """The truth's per-step fields of sub-envs just reset (copies: the last infos keep theirs)."""
        for key, value in self._truth_step.items():
            value = self._truth_step[key] = value.copy()
            value[indices] = False if value.dtype == bool else 0.0

    def _state_info(self) -> dict[str, Any]:
        """The state keys at the measured poses, and the truth."""
        plant, step = self._plant, self._truth_step
        if plant is None:
            x, y, theta = self._x, self._y, self._theta
        else:
            x, y, theta = self._measured
        # The feasible speed goes out as it is (_own_outputs copies before writing); s is the
        # robots' state, which the next step starts from: the caller gets a copy to edit.
        self._given = True
        info = state_info(x, y, theta, self._s.copy(), self._ev, self._u_feasible, NUMPY)
        if plant is None:  # the measured keys are the true ones (shared, not copied)
            pose, errors, constant = info["pose"], info["tracking_errors"], self._nominal_truth
        else:
            pose = np.stack([self._x, self._y, self._theta], axis=-1)
            errors = self._true_errors.T.copy()
            constant = {
                "q_max": plant.limit_ratio * self.config.robot.q_max,
                "wheel_distance": plant.wheel_distance.copy(),
                "traction": plant.traction.T.copy(),
            }
        info[TRUTH_KEY] = truth_info(
            self._all,
            pose=pose,
            tracking_errors=errors,
            q_max=constant["q_max"],
            wheel_distance=constant["wheel_distance"],
            traction=constant["traction"],
            wheel_speeds_applied=step["wheel_speeds_applied"],
            wheel_speeds_motor=step["wheel_speeds_motor"],
            wheel_speeds_effective=step["wheel_speeds_effective"],
            body_velocity=step["body_velocity"],
            saturated=step["saturated"],
        )
        return info

    def _check_actions(self, actions: Any) -> np.ndarray:
        try:
            a = np.asarray(actions)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numbers (u_R in m/s), got {actions!r}") from None
        if a.dtype.kind not in "fiu":  # booleans, complex numbers and objects are not speeds
            raise ValueError(f"actions must be real numbers (u_R in m/s), got dtype {a.dtype}")
        if a.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise ValueError(f"actions must have shape ({self.num_envs}, 1) or ({self.num_envs},), got {a.shape}")
        a = a.reshape(self.num_envs).astype(float)
        if np.count_nonzero(np.isfinite(a)) < self.num_envs:  # count_nonzero: no ufunc reduction (as .all() is)
            raise ValueError(f"actions must be finite, got {a[~np.isfinite(a)][:3]!r}")
        low, high = self._action_bounds
        np.minimum(np.maximum(a, low, out=a), high, out=a)  # in place: a is astype's copy
        u_R = speed_from_action(self.config, a) if self.config.action_scale is ActionScale.UNIT else a
        self._standstill = standstill_steps(self._standstill, u_R, self.config)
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
                ``"reset_mask"`` (N booleans, or N of 0 and 1) to reset only some of them.

        Returns:
            The observations (N, n) and the infos (the state keys and ``"path"``).
        """
        n = self.num_envs
        options = {} if options is None else dict(options)
        mask = options.pop("reset_mask", None)
        mask = self._all if mask is None else boolean_mask("options['reset_mask']", mask, n)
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
        return self._obs, infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every sub-env with its u_R (m/s); autoreset as ``autoreset_mode`` says (module docstring).

        In the default next-step mode a sub-env that ended at this step is reset at the *next*
        call (its action there is ignored); in same-step mode it is reset in this call.  One
        path through the same stages as the single env, for the paper's robot and every
        perturbation alike.
        """
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self.autoreset_mode is AutoresetMode.DISABLED and np.count_nonzero(self._autoreset):
            ended = np.flatnonzero(self._autoreset).tolist()
            raise RuntimeError(
                f"sub-envs {ended} ended and autoreset_mode is 'disabled': reset them with "
                "reset(options={'reset_mask': mask}) before the next step"
            )
        plant, ev = self._plant, self._ev
        u_R = self._check_actions(actions)
        u_act = u_R if plant is None else plant.send(u_R)  # the actuation delay
        state = State(self._x, self._y, self._theta, self._s)
        # The cost, the motion and the step's info keys: compiled on the paper's robots (the same stages)
        cost, moved, step_keys, rewards = (self._batched_step or self._transition)(state, u_act, ev)
        step_keys["action"] = u_R
        self._truth_step = self._truth_of_step(ev, u_act, moved, step_keys, cost.saturated)
        self._x, self._y, self._theta, self._s = moved.x, moved.y, moved.theta, moved.s
        self._steps += 1
        if plant is not None:  # the sub-envs reset at this step measure at their reset
            skip = self._autoreset if self.autoreset_mode is AutoresetMode.NEXT_STEP else ~self._all
            self._sense(np.flatnonzero(~skip))
        self._evaluate(self._groups)
        return self._finish_step(rewards, step_keys)

    def _transition(
        self, state: State, u_act: np.ndarray, ev: LawEvaluation
    ) -> tuple[StageCost, Any, dict[str, Any], np.ndarray]:
        """A step's stages from ``state`` with the speeds acting ``u_act``: cost, motion, info keys and rewards.

        What ``_batched_step`` computes compiled on the paper's robots; on a perturbed one the
        cost is on what really happens and the info on what its controller's nominal model believes.
        """
        cfg, plant = self.config, self._plant
        e = self._true_errors
        true_ev = ev if plant is None else ev._replace(x_e=e[0], y_e=e[1], theta_e=e[2])
        q_true = None if plant is None else plant.limit_ratio * cfg.robot.q_max
        cost = stage_cost(cfg, true_ev, u_act, NUMPY, q_true)  # on what really happens
        moved = advance(state, u_act, ev.law, cfg, self._saturation, self._drive(), NUMPY)
        believed = moved
        if plant is not None:  # the controller's nominal model of the step
            _, applied, _, _, body = drive_wheels(ev.law, u_act, cfg.robot, self._saturation, None, NUMPY)
            believed = moved._replace(applied=applied, body=body)
            if plant.lag is not None:
                self._motor = np.stack(np.broadcast_arrays(*moved.motor))
        return cost, moved, step_info(u_act, ev, believed, cost), -cost.total  # before the law is re-evaluated

    def _drive(self) -> Drive:
        """The robots' wheels for this step: the paper's, or each episode's perturbed ones."""
        if self._plant is None:
            return self._ideal_drive
        m = self._motor
        return self._plant.drive((m[0], m[1], m[2]))

    def _truth_of_step(
        self, ev: LawEvaluation, u_act: np.ndarray, moved: Any, step_keys: dict[str, Any], saturated: np.ndarray
    ) -> dict[str, np.ndarray]:
        """The truth's per-step fields: the step's own keys on the paper's robot, the plant's otherwise."""
        if self._plant is None:
            applied = step_keys["wheel_speeds_applied"]
            return {
                "wheel_speeds_applied": applied,
                "wheel_speeds_motor": applied,
                "wheel_speeds_effective": applied,
                "body_velocity": step_keys["body_velocity"],
                "saturated": saturated,
            }
        truth = {k: np.stack(np.broadcast_arrays(*getattr(moved, f)), axis=-1) for k, f in _TRUTH_WHEELS.items()}
        truth["saturated"] = over_limit(ev.law, u_act, self._plant.limit_ratio * self.config.robot.q_max)
        return truth

    def _finish_step(
        self, rewards: np.ndarray, step_keys: dict[str, Any]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Episode ends, infos and autoreset after the sub-envs moved."""
        terminated = self._off_path | self._path_end
        truncated = self._steps >= self.max_episode_steps
        step_keys.update(off_path=self._off_path, path_end=self._path_end)
        step_keys.update(self._state_info())  # (which marks these arrays handed out)
        if self.autoreset_mode is AutoresetMode.NEXT_STEP:
            resetting = self._autoreset.copy()
            self._autoreset = terminated | truncated
            if np.count_nonzero(resetting):  # the sub-envs that ended at the last step start again now
                rewards[resetting] = 0.0
                terminated[resetting] = False
                truncated[resetting] = False
                self._autoreset[resetting] = False
                infos = self._reset_step_infos(resetting, step_keys)
                return self._obs, rewards, terminated, truncated, infos
        elif self.autoreset_mode is AutoresetMode.DISABLED:
            self._autoreset = terminated | truncated  # the caller resets them (reset_mask)
        else:
            done = terminated | truncated
            if np.count_nonzero(done):  # the sub-envs that ended at this step start again now
                final_obs = np.full(self.num_envs, None, dtype=object)
                for i in np.flatnonzero(done):
                    final_obs[i] = self._obs[i].copy()
                infos = self._reset_step_infos(done, step_keys)
                infos.update(
                    final_obs=final_obs,
                    _final_obs=done,
                    final_info=_masked(step_keys, done),
                    _final_info=done,
                )
                return self._obs, rewards, terminated, truncated, infos
        infos = {**step_keys, **self._all_masks}
        return self._obs, rewards, terminated, truncated, infos

    def _reset_step_infos(self, resetting: np.ndarray, step_keys: dict[str, Any]) -> dict[str, Any]:
        """Reset the sub-envs ``resetting`` at the end of a step; the step's infos around it.

        The step's own keys (:data:`~omr_gym.info.STEP_KEYS`, the episode end included) are masked
        to the sub-envs still running; the state keys are those after the reset, for all;
        ``"path"`` is given for the sub-envs reset, as Gymnasium's ``SyncVectorEnv`` gives the
        reset's info.
        """
        self._reset_envs(np.flatnonzero(resetting), {})
        running = ~resetting
        infos = _masked({k: step_keys[k] for k in STEP_KEYS}, running)
        infos.update(self._state_info())
        infos.update({"_" + k: self._all for k in STATE_KEYS})
        paths = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(resetting):
            paths[i] = self.paths[i]
        infos.update(path=paths, _path=resetting)
        return infos

    @property
    def started(self) -> bool:
        """Whether ``reset()`` has been called."""
        return self._started

    def set_autoreset_mode(self, mode: str | AutoresetMode) -> None:
        """Choose next-step, same-step or disabled autoreset before the first ``reset()``."""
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
    """``values`` for the sub-envs in ``mask``, with Gymnasium's ``"_" + key`` masks; nothing when none.

    The other slots hold what ``SyncVectorEnv`` holds there: 0 or False in numeric arrays,
    None in object arrays; a nested dict (``info["truth"]``) is masked field by field.
    """
    if not mask.any():
        return {}
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key.startswith("_"):
            continue
        if isinstance(value, dict):
            out[key] = _masked(value, mask)
        elif value.dtype == object:
            out[key] = np.where(mask, value, None)
        else:
            out[key] = np.where(mask.reshape(mask.shape + (1,) * (value.ndim - 1)), value, np.zeros((), value.dtype))
        out["_" + key] = mask
    return out


def _constant_truth(q_max: float, wheel_distance: float, n: int) -> dict[str, np.ndarray]:
    """The paper's robot's truth fields that never change: read-only arrays shared by every info."""
    constant = {"q_max": np.full(n, q_max), "wheel_distance": np.full(n, wheel_distance), "traction": np.ones((n, 3))}
    for value in constant.values():
        value.setflags(write=False)
    return constant


def _autoreset_mode(mode: str | AutoresetMode) -> AutoresetMode:
    """Gymnasium's ``AutoresetMode`` (NEXT_STEP, SAME_STEP or DISABLED) from a member or its name."""
    if isinstance(mode, AutoresetMode) and mode in _AUTORESET_MODES.values():
        return mode
    key = mode.lower().replace("-", "").replace("_", "") if isinstance(mode, str) else None
    if key not in _AUTORESET_MODES:
        raise ValueError(
            f"unknown autoreset_mode {mode!r}; valid choices: 'next-step' (Gymnasium's default, what its "
            "vector wrappers need), 'same-step' (what SB3 needs) and 'disabled' (the caller resets with "
            "reset_mask), or AutoresetMode.NEXT_STEP / SAME_STEP / DISABLED"
        )
    return _AUTORESET_MODES[key]


_AUTORESET_MODES = {
    "nextstep": AutoresetMode.NEXT_STEP,
    "samestep": AutoresetMode.SAME_STEP,
    "disabled": AutoresetMode.DISABLED,
}


def _fields(ev: LawEvaluation) -> tuple[Any, ...]:
    return (*ev.frame, ev.x_e, ev.y_e, ev.theta_e, *ev.law)


def _empty_evaluation(n: int) -> LawEvaluation:
    frame = PathFrame(*(np.zeros(n) for _ in PathFrame._fields))
    law = LawOutput(*(np.zeros(n) for _ in LawOutput._fields))
    return LawEvaluation(frame, np.zeros(n), np.zeros(n), np.zeros(n), law)


def _copied_evaluation(ev: LawEvaluation) -> LawEvaluation:
    """An evaluation of (N,) arrays with arrays of its own (broadcast values made full)."""
    n = len(ev.x_e)
    fields = [np.array(np.broadcast_to(f, (n,)), dtype=float) for f in _fields(ev)]
    nf = len(PathFrame._fields)
    frame = PathFrame(*fields[:nf])
    law = LawOutput(*fields[nf + 3 :])
    return LawEvaluation(frame, fields[nf], fields[nf + 1], fields[nf + 2], law)
