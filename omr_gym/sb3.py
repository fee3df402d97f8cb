"""Stable-Baselines3 adapters for the batched env (this module imports SB3 and torch).

:class:`SB3VecEnv` presents an :class:`~omr_gym.vector_env.OMRPathFollowVectorEnv` as
SB3's ``VecEnv``; :class:`SB3WheelLimitGuard` applies the wheel-limit guard
(:mod:`omr_gym.guard`) to every action of such a ``VecEnv``.  They live apart from
:mod:`omr_gym.vector_env` so that the batched env itself needs only NumPy and Gymnasium.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn, VecEnvWrapper

from omr_gym.guard import guard_speed
from omr_gym.info import INFO_KEYS, STATE_KEYS
from omr_gym.observation import action_from_speed, speed_from_action
from omr_gym.vector_env import OMRPathFollowVectorEnv

__all__ = ["SB3VecEnv", "SB3WheelLimitGuard", "sub_env", "vec_indices"]

#: Keys of the env's info that SB3VecEnv can copy into its per-env info dicts.
COPYABLE_KEYS = tuple(k.name for k in INFO_KEYS if k.when != "reset")


class SB3VecEnv(VecEnv):
    """Stable-Baselines3's ``VecEnv`` over an :class:`OMRPathFollowVectorEnv`.

    SB3 semantics: ``step_wait`` returns ``(obs, rewards, dones, infos)`` with ``dones =
    terminated | truncated``; a finished sub-env is already reset (the env's SAME_STEP
    autoreset), its last observation is ``infos[i]["terminal_observation"]`` and
    ``infos[i]["TimeLimit.truncated"]`` says it ended by the time limit only.  ``seed(s)``
    seeds sub-env i with ``s + i`` at the next ``reset()``, like SB3's ``DummyVecEnv``.

    Episode statistics are recorded as SB3's ``Monitor`` does: the info of the step that
    ends an episode holds ``"episode": {"r": return, "l": length, "t": seconds since the
    adapter was built}``, so SB3's logger (``rollout/ep_rew_mean``) and
    ``evaluate_policy`` see whole episodes without a ``VecMonitor`` (``env_is_wrapped``
    answers True for ``Monitor``, so wrapping it in ``VecMonitor`` is not needed either).

    Building N info dicts is the slow part of a step, so only the keys in ``info_keys``
    (keys of :data:`omr_gym.info.INFO_KEYS` given at every step, e.g. ``("saturated",)``)
    are copied into them.

    SB3 needs same-step autoreset: a batched env that has not been reset yet is switched
    to ``AutoresetMode.SAME_STEP`` (the adapter owns it from then on); one already
    running in next-step mode is refused.

    Args:
        venv: the batched env.
        info_keys: info keys to copy into each sub-env's info dict.
    """

    def __init__(self, venv: OMRPathFollowVectorEnv, info_keys: Sequence[str] = ()) -> None:
        venv = getattr(venv, "unwrapped", venv)
        if not isinstance(venv, OMRPathFollowVectorEnv):
            raise ValueError(
                f"SB3VecEnv adapts omr_gym's batched env, got {type(venv).__name__}: build it with "
                "gym.make_vec('OMRPathFollow-v0', num_envs=N, vectorization_mode='vector_entry_point') "
                "(for other vector envs use SB3's DummyVecEnv or SubprocVecEnv)"
            )
        if isinstance(info_keys, str):
            raise ValueError(f"info_keys must be a sequence of key names, got the string {info_keys!r}")
        unknown = [k for k in info_keys if k not in COPYABLE_KEYS]
        if unknown:
            raise ValueError(
                f"info_keys {unknown} are not given at every step; valid keys: {', '.join(COPYABLE_KEYS)} "
                "(a sub-env's current path is get_attr('path'))"
            )
        if venv.autoreset_mode is not AutoresetMode.SAME_STEP:
            if venv.started:
                raise ValueError(
                    "SB3VecEnv needs a batched env in same-step autoreset mode; this one is already running in "
                    f"{venv.autoreset_mode.value} mode: build it with autoreset_mode='same-step'"
                )
            venv.set_autoreset_mode(AutoresetMode.SAME_STEP)
        self.venv = venv
        self.info_keys = tuple(info_keys)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(venv.num_envs)
        self._lengths = np.zeros(venv.num_envs, dtype=np.int64)
        self._t0 = time.perf_counter()
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self) -> np.ndarray:
        """Reset every sub-env (with the seeds and options set by ``seed``/``set_options``)."""
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        options = self._options[0]
        if any(o != options for o in self._options):
            raise ValueError("SB3VecEnv applies one set of reset options to every sub-env")
        obs, infos = self.venv.reset(seed=seeds, options=options or None)
        self.reset_infos = [{k: sub_env(infos[k], i) for k in (*STATE_KEYS, "path")} for i in range(self.num_envs)]
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        """Store the actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        """Step the batched env; SB3's (obs, rewards, dones, infos)."""
        obs, rewards, terminated, truncated, infos = self.venv.step(self._actions)
        dones = terminated | truncated
        out: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        final = infos.get("final_info", {})
        for key in self.info_keys:
            now: Any = infos.get(key)  # absent when every sub-env has just been reset
            last: Any = final.get(key)  # a finished episode's last step
            for i in range(self.num_envs):
                out[i][key] = sub_env(last if last is not None and (dones[i] or now is None) else now, i)
        self._returns += rewards
        self._lengths += 1
        elapsed = round(time.perf_counter() - self._t0, 6)
        for i in map(int, np.flatnonzero(dones)):
            out[i]["terminal_observation"] = infos["final_obs"][i]
            out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            out[i]["episode"] = {"r": float(self._returns[i]), "l": int(self._lengths[i]), "t": elapsed}
        self._returns[dones] = 0.0
        self._lengths[dones] = 0
        return obs, rewards.astype(np.float32), dones, out

    def close(self) -> None:
        """Close the batched env."""
        self.venv.close()

    def _indices(self, indices: int | Iterable[int] | None) -> list[int]:
        return vec_indices(indices, self.num_envs)

    def get_attr(self, attr_name: str, indices: int | Iterable[int] | None = None) -> list[Any]:
        """Attributes of the batched env (the same for every sub-env; ``"path"``: each one's)."""
        idx = self._indices(indices)
        if attr_name == "path":
            return [self.venv.paths[i] for i in idx]
        value = getattr(self.venv, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: int | Iterable[int] | None = None) -> None:
        """Set an attribute of the batched env (all sub-envs at once only)."""
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError("SB3VecEnv sets attributes of the batched env, i.e. of every sub-env at once")
        setattr(self.venv, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: int | Iterable[int] | None = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method of the batched env, which acts on every sub-env at once.

        ``reset`` on some sub-envs only is supported (through the env's ``reset_mask``);
        it starts the episode statistics (return, length) of the sub-envs it resets afresh,
        as ``Monitor`` does on a reset.  Any other method with a subset of ``indices`` is
        refused rather than silently applied to every sub-env.
        """
        idx = self._indices(indices)
        if method_name == "reset":
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[idx] = True
            if not mask.all():
                method_kwargs["options"] = {**dict(method_kwargs.get("options") or {}), "reset_mask": mask}
            result = self.venv.reset(*method_args, **method_kwargs)
            self._returns[mask] = 0.0
            self._lengths[mask] = 0
            return [result for _ in idx]
        if len(idx) != self.num_envs:
            raise ValueError(
                f"SB3VecEnv.env_method({method_name!r}) acts on every sub-env at once; "
                f"indices={indices!r} selects {len(idx)} of {self.num_envs}"
            )
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type, indices: int | Iterable[int] | None = None) -> list[bool]:
        """True for SB3's ``Monitor`` (the adapter records episodes as it does), else False."""
        return [wrapper_class is Monitor for _ in self._indices(indices)]


class SB3WheelLimitGuard(VecEnvWrapper):
    """u_R = :func:`~omr_gym.guard.guard_speed` (action, largest feasible u_R), per sub-env.

    The same guard as :class:`omr_gym.guard.WheelLimitGuard`, for an :class:`SB3VecEnv`
    (directly or under other wrappers); the limits are read from the batched env's current
    states.
    """

    def __init__(self, venv: VecEnv) -> None:
        super().__init__(venv)
        inner: Any = venv
        while not isinstance(inner, SB3VecEnv):
            if not hasattr(inner, "venv"):
                raise ValueError("SB3WheelLimitGuard needs an SB3VecEnv (possibly wrapped) underneath")
            inner = inner.venv
        self._batched = inner.venv

    def reset(self) -> Any:
        """Reset the wrapped env."""
        return self.venv.reset()

    def step_async(self, actions: np.ndarray) -> None:
        """Clip the actions to the action box, then apply the guard (to u_R, under either action scale)."""
        cfg = self._batched.config
        limit = self._batched.max_feasible_speed.reshape(-1, 1)
        low, high = action_from_speed(cfg, 0.0), action_from_speed(cfg, cfg.u_max)  # the action box
        clipped = np.clip(np.asarray(actions, dtype=float).reshape(-1, 1), low, high)
        self.venv.step_async(action_from_speed(cfg, guard_speed(speed_from_action(cfg, clipped), limit)))

    def step_wait(self) -> VecEnvStepReturn:
        """Step the wrapped env."""
        return self.venv.step_wait()


def sub_env(value: Any, i: int) -> Any:
    """Sub-env i's entry of a batched info value (a nested dict, such as ``info["truth"]``, field by field)."""
    if isinstance(value, dict):
        return {k: sub_env(v, i) for k, v in value.items() if not k.startswith("_")}
    return value[i]


def vec_indices(indices: int | Iterable[int] | None, num_envs: int) -> list[int]:
    """SB3's ``indices`` argument (None: every sub-env, one index, or several) as a list."""
    if indices is None:
        return list(range(num_envs))
    if isinstance(indices, (int, np.integer)):
        return [int(indices)]
    return [int(i) for i in indices]
