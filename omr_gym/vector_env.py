"""A native batched ``OMRPathFollow-v0``: N robots stepped at once in NumPy.

:class:`OMRPathFollowVectorEnv` is the env's ``vector_entry_point``::

    import gymnasium as gym
    import omr_gym
    envs = gym.make_vec("OMRPathFollow-v0", num_envs=256, vectorization_mode="vector_entry_point")

It calls the same functions as the single env (:mod:`omr_gym.env`'s ``initial_state``,
``observe``, ``stage_cost``, ``episode_end``; :func:`omr_gym.dynamics.evaluate_law` and
:func:`~omr_gym.dynamics.advance`; :func:`omr_gym.saturation.saturate`), on arrays of shape
(N,) instead of floats, so sub-env i seeded with ``seed + i`` follows
``gym.make("OMRPathFollow-v0", ...).reset(seed=seed + i)`` step for step (to rounding, 1e-12
in the tests).

Autoreset: ``AutoresetMode.SAME_STEP`` (``metadata["autoreset_mode"]``).  When sub-env i
ends (terminated, or truncated by the time limit of ``max_episode_steps`` steps, 1200 by
default), the same ``step`` call resets it: the returned observation is the first one of
its next episode, ``infos["final_obs"][i]`` is the last observation of the finished one and
``infos["final_info"]`` holds that step's info (each key masked by ``"_" + key``, Gymnasium's
convention).  No action is wasted on a reset step, which is also what Stable-Baselines3
expects (:class:`SB3VecEnv` adapts the env to SB3's ``VecEnv`` interface).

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
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from omr_gym.control_law import max_feasible_speed
from omr_gym.dynamics import LawEvaluation, advance, evaluate_law
from omr_gym.env import (
    action_space,
    check_reset_options,
    episode_end,
    initial_state,
    make_config,
    make_env_path,
    observation_space,
    observe,
    stage_cost,
)
from omr_gym.paths import Path
from omr_gym.saturation import Saturation, saturate

__all__ = ["OMRPathFollowVectorEnv", "SB3VecEnv"]

STATE_KEYS = ("s", "pose", "tracking_errors", "max_feasible_speed")
STEP_KEYS = (
    "wheel_speeds_commanded", "wheel_speeds_applied", "body_velocity", "saturated", "speed",
    "virtual_vehicle_speed", "action", "cost_tracking", "cost_speed", "cost_wheel", "off_path",
    "path_end",
)


class OMRPathFollowVectorEnv(VectorEnv):
    """N copies of ``OMRPathFollow-v0`` stepped together (see the module docstring).

    Args:
        num_envs: number of sub-envs N.
        path: one path spec for all sub-envs (``"eight"``, ``"circle"``, ``"line"``,
            ``"random"``, a ``Path`` or waypoints), as in the single env.
        paths: alternatively N path specs, sub-env i gets ``paths[i]``.
        max_episode_steps: time limit in steps (truncation), 1200 = 60 s by default.
        Every other keyword argument is the single env's (``saturation``, ``observation``,
        ``u_ref``, ``wheel_penalty``, ...), with the same defaults and validation.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        path: Any = "eight",
        theta_d: Any = None,
        saturation: str | Saturation = "clip",
        priority_share: float = 0.5,
        robot: Any = None,
        q_max: float | None = None,
        gains: Any = None,
        u_ref: float = 0.2,
        u_max: float = 0.4,
        dt: float = 0.05,
        integrator: str = "euler",
        Q: tuple[float, float, float] = (0.1, 1.0, 0.1),
        R: float = 0.01,
        wheel_penalty: float = 0.0,
        max_distance: float = 1.5,
        observation: str = "errors",
        max_episode_steps: int = 1200,
        paths: Sequence[Any] | None = None,
        render_mode: str | None = None,
    ) -> None:
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if not (isinstance(max_episode_steps, (int, np.integer)) and max_episode_steps >= 1):
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if render_mode is not None:
            raise ValueError(f"the batched env does not render (render_mode={render_mode!r}); "
                             "render a single env instead")
        self.num_envs = n = int(num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = None
        self.config = make_config(
            saturation=saturation, priority_share=priority_share, robot=robot, q_max=q_max,
            gains=gains, u_ref=u_ref, u_max=u_max, dt=dt, integrator=integrator, Q=Q, R=R,
            wheel_penalty=wheel_penalty, max_distance=max_distance, observation=observation,
        )
        self._theta_d = theta_d
        if paths is None:
            specs = [path] * n
        else:
            specs = list(paths)
            if len(specs) != n:
                raise ValueError(f"paths must give one spec per sub-env ({n}), got {len(specs)}")
        self._random = np.array([isinstance(p, str) and p == "random" for p in specs])
        built: dict[Any, Path] = {}
        self.paths: list[Path] = []
        for spec in specs:  # one Path object per distinct spec, so that sub-envs share it
            key = spec if isinstance(spec, str) else id(spec)
            if key not in built:
                built[key] = make_env_path(spec, self._theta_d, 0)
            self.paths.append(built[key])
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

    # ------------------------------------------------------------------ helpers
    def _regroup(self) -> None:
        """Sub-env indices per distinct Path object (a slice when one path serves all)."""
        groups: dict[int, tuple[Path, list[int]]] = {}
        for i, p in enumerate(self.paths):
            groups.setdefault(id(p), (p, []))[1].append(i)
        if len(groups) == 1:
            self._groups = [(self.paths[0], slice(None))]
        else:
            self._groups = [(p, np.array(idx)) for p, idx in groups.values()]

    def _subgroups(self, indices: np.ndarray):
        groups: dict[int, tuple[Path, list[int]]] = {}
        for i in indices:
            p = self.paths[i]
            groups.setdefault(id(p), (p, []))[1].append(i)
        return [(p, np.array(idx)) for p, idx in groups.values()]

    def _evaluate(self, groups) -> None:
        """Law, feasible speed, observation and episode end at the current state."""
        cfg = self.config
        for path, idx in groups:
            x, y, theta, s = self._x[idx], self._y[idx], self._theta[idx], self._s[idx]
            ev = evaluate_law(x, y, theta, s, path, cfg.robot, cfg.gains)
            u_feasible = max_feasible_speed(ev.law, cfg.robot.q_max)
            for dst, src in zip(_fields(self._ev), _fields(ev), strict=True):
                dst[idx] = src
            self._u_feasible[idx] = u_feasible
            self._obs[idx] = observe(cfg, path, ev, theta, s, u_feasible, self._low, self._high)
            self._off_path[idx], self._path_end[idx] = episode_end(cfg, path, ev, s)

    def _reset_one(self, i: int, options: dict) -> None:
        if self.rngs[i] is None:
            self.rngs[i] = seeding.np_random()[0]
        if self._random[i]:
            self.paths[i] = make_env_path("random", self._theta_d, self.rngs[i])
        self._x[i], self._y[i], self._theta[i], self._s[i] = initial_state(self.paths[i], self.rngs[i], options)
        self._steps[i] = 0

    def _reset_envs(self, indices: np.ndarray, options: dict) -> None:
        for i in indices:
            self._reset_one(int(i), options)
        if self._random[indices].any():
            self._regroup()
        everything = len(indices) == self.num_envs
        self._evaluate(self._groups if everything else self._subgroups(indices))

    def _state_info(self) -> dict[str, np.ndarray]:
        ev = self._ev
        return {
            "s": self._s.copy(),
            "pose": np.stack([self._x, self._y, self._theta], axis=-1),
            "tracking_errors": np.stack([ev.x_e, ev.y_e, ev.theta_e], axis=-1),
            "max_feasible_speed": self._u_feasible.copy(),
        }

    def _saturate(self, q: np.ndarray) -> np.ndarray:
        cfg = self.config
        return saturate(q, cfg.saturation, cfg.robot, cfg.priority_share)

    def _check_actions(self, actions) -> np.ndarray:
        try:
            a = np.asarray(actions, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be numbers (u_R in m/s), got {actions!r}") from None
        if a.shape not in ((self.num_envs,), (self.num_envs, 1)):
            raise ValueError(f"actions must have shape ({self.num_envs}, 1) or ({self.num_envs},), got {a.shape}")
        a = a.reshape(self.num_envs)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"actions must be finite, got {a[~np.isfinite(a)][:3]!r}")
        return np.minimum(np.maximum(a, 0.0), self.config.u_max)

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | Sequence[int | None] | None = None, options: dict | None = None):
        """Reset the sub-envs; ``seed`` (int: sub-env i gets ``seed + i``; or one per sub-env)
        re-seeds their generators.  ``options`` are the single env's reset options, applied
        to every sub-env, plus ``"reset_mask"`` (N bools) to reset only some of them."""
        n = self.num_envs
        options = {} if options is None else dict(options)
        mask = options.pop("reset_mask", None)
        mask = self._all if mask is None else np.asarray(mask, dtype=bool)
        if mask.shape != (n,):
            raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
        if not self._started and not mask.all():
            raise ValueError("the first reset() must reset every sub-env (no reset_mask)")
        options = check_reset_options(options)
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed must be an int or one seed per sub-env ({n}), got {len(seeds)}")
        for i in np.flatnonzero(mask):
            if seeds[i] is not None:
                self.rngs[i] = seeding.np_random(int(seeds[i]))[0]
        self._reset_envs(np.flatnonzero(mask), options)
        self._started = True
        infos: dict[str, Any] = self._state_info()
        infos["path"] = np.empty(n, dtype=object)
        infos["path"][:] = self.paths
        infos = {**infos, **{"_" + k: mask for k in infos}}
        return self._obs.copy(), infos

    def step(self, actions):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        u_R = self._check_actions(actions)
        cfg = self.config
        ev = self._ev
        cost_tracking, cost_speed, cost_wheel, saturated = stage_cost(cfg, ev, u_R)
        # Every strategy returns feasible wheel speeds unchanged, bit for bit, so saturating
        # all sub-envs applies the same speeds as the single env's "only when over q_max".
        nx, ny, nth, ns, q_cmd, q_app, body = advance(
            self._x, self._y, self._theta, self._s, u_R, ev.law, cfg.robot, cfg.dt, cfg.integrator,
            None if cfg.saturation is Saturation.NONE else self._saturate)
        step_info = {
            "wheel_speeds_commanded": np.stack(q_cmd, axis=-1),
            "wheel_speeds_applied": np.stack(np.broadcast_arrays(*q_app), axis=-1),
            "body_velocity": np.stack(body, axis=-1),
            "saturated": saturated,
            "speed": np.hypot(body[0], body[1]),
            "virtual_vehicle_speed": ev.law.k_s * u_R,
            "action": u_R,
            "cost_tracking": cost_tracking,
            "cost_speed": cost_speed,
            "cost_wheel": cost_wheel,
        }
        rewards = -(cost_tracking + cost_speed + cost_wheel)
        self._x, self._y, self._theta, self._s = nx, ny, nth, ns
        self._steps += 1
        self._evaluate(self._groups)
        terminated = self._off_path | self._path_end
        truncated = self._steps >= self.max_episode_steps
        step_info["off_path"], step_info["path_end"] = self._off_path.copy(), self._path_end.copy()
        step_info.update(self._state_info())
        done = terminated | truncated
        if not done.any():
            infos = {**step_info, **{"_" + k: self._all for k in step_info}}
            return self._obs.copy(), rewards, terminated, truncated, infos

        final_obs = self._obs.copy()
        indices = np.flatnonzero(done)
        self._reset_envs(indices, {})
        running = ~done
        infos = {k: step_info[k] for k in STEP_KEYS}
        infos.update({"_" + k: running for k in STEP_KEYS})
        infos.update(self._state_info())
        infos.update({"_" + k: self._all for k in STATE_KEYS})
        paths = np.full(self.num_envs, None, dtype=object)
        for i in indices:
            paths[i] = self.paths[i]
        infos.update(path=paths, _path=done)
        infos.update(final_obs=final_obs, _final_obs=done,
                     final_info={**step_info, **{"_" + k: done for k in step_info}}, _final_info=done)
        return self._obs.copy(), rewards, terminated, truncated, infos

    @property
    def state(self) -> np.ndarray:
        """(N, 4) array of (x, y, theta, s): poses in m, m, rad and the virtual vehicles' arc lengths."""
        return np.stack([self._x, self._y, self._theta, self._s], axis=-1)

    @property
    def max_feasible_speed(self) -> np.ndarray:
        """(N,) largest u_R in m/s that keeps every commanded wheel within q_max at the current
        states (``info["max_feasible_speed"]`` of each sub-env)."""
        return self._u_feasible.copy()

    @property
    def elapsed_steps(self) -> np.ndarray:
        """Steps taken in each sub-env's current episode."""
        return self._steps.copy()


class SB3VecEnv(VecEnv):
    """Stable-Baselines3's ``VecEnv`` over an :class:`OMRPathFollowVectorEnv`.

    SB3 semantics: ``step_wait`` returns ``(obs, rewards, dones, infos)`` with ``dones =
    terminated | truncated``; a finished sub-env is already reset (the env's SAME_STEP
    autoreset), its last observation is ``infos[i]["terminal_observation"]`` and
    ``infos[i]["TimeLimit.truncated"]`` says it ended by the time limit only.  ``seed(s)``
    seeds sub-env i with ``s + i`` at the next ``reset()``, like SB3's ``DummyVecEnv``.

    Building N info dicts is the slow part of a step, so only the keys in ``info_keys``
    (of the env's info, e.g. ``("saturated",)``) are copied into them.
    """

    def __init__(self, venv: OMRPathFollowVectorEnv, info_keys: Sequence[str] = ()) -> None:
        self.venv = venv
        self.info_keys = tuple(info_keys)
        self._actions: np.ndarray | None = None
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0]
        if any(o != options for o in self._options):
            raise ValueError("SB3VecEnv applies one set of reset options to every sub-env")
        obs, infos = self.venv.reset(seed=seeds, options=options or None)
        self.reset_infos = [{k: infos[k][i] for k in ("s", "pose", "max_feasible_speed", "path")}
                            for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for key in self.info_keys:
            values = infos[key]
            if dones.any() and key in infos["final_info"]:  # a finished episode's last step
                values = np.where(_column(dones, values), infos["final_info"][key], values)
            for i, v in enumerate(values):
                out[i][key] = v
        for i in np.flatnonzero(dones):
            out[i]["terminal_observation"] = infos["final_obs"][i]
            out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        self.venv.close()

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """Attributes of the batched env, the same for every sub-env, except ``"path"``
        (sub-env i's current path)."""
        idx = self._indices(indices)
        if attr_name == "path":
            return [self.venv.paths[i] for i in idx]
        value = getattr(self.venv, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError("SB3VecEnv sets attributes of the batched env, i.e. of every sub-env at once")
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]


def _column(mask: np.ndarray, values: np.ndarray) -> np.ndarray:
    return mask.reshape(mask.shape + (1,) * (np.ndim(values) - 1))


def _fields(ev: LawEvaluation) -> tuple:
    return (*ev.frame, ev.x_e, ev.y_e, ev.theta_e, *ev.law)


def _empty_evaluation(n: int) -> LawEvaluation:
    from omr_gym.control_law import LawOutput
    from omr_gym.paths import PathFrame

    frame = PathFrame(*(np.zeros(n) for _ in PathFrame._fields))
    law = LawOutput(*(np.zeros(n) for _ in LawOutput._fields))
    return LawEvaluation(frame, np.zeros(n), np.zeros(n), np.zeros(n), law)
