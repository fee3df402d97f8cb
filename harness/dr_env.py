"""PPO's training env under domain randomisation: sub-envs at several perturbation scales.

The batched env (:class:`~omr_gym.vector_env.OMRPathFollowVectorEnv`) has one configuration,
so one perturbation scale, for all its sub-envs.  :class:`ConcatVecEnv` puts several of them
(each behind :class:`omr_gym.sb3.SB3VecEnv`) side by side as one SB3 ``VecEnv``, and
:class:`VecCommandHistory` appends the last D commands sent to every observation, as
:class:`omr_gym.history.CommandHistory` does for one env, so that sub-envs with different
delays give observations of one length.

Seeds: ``seed(s)`` seeds the sub-envs with ``base + 1000 * s + i`` (i the sub-env's index),
``base`` >= 100000, so that SB3's own ``env.seed(model seed)`` cannot reset a training
sub-env with an evaluation seed.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvStepReturn, VecEnvWrapper

from omr_gym.history import HistoryBuffer, history_space
from omr_gym.sb3 import vec_indices

__all__ = ["ConcatVecEnv", "VecCommandHistory"]


class ConcatVecEnv(VecEnv):
    """Several SB3 ``VecEnv`` with the same spaces as one, sub-envs in order.

    Args:
        envs: the parts.
        seed_base: sub-env i of the whole is seeded ``seed_base + 1000 * s + i`` by ``seed(s)``.
    """

    def __init__(self, envs: Sequence[VecEnv], seed_base: int) -> None:
        if not envs:
            raise ValueError("ConcatVecEnv needs at least one VecEnv")
        first = envs[0]
        for env in envs[1:]:
            if env.observation_space != first.observation_space or env.action_space != first.action_space:
                raise ValueError("ConcatVecEnv's parts must have the same observation and action spaces")
        self.envs = list(envs)
        self.seed_base = int(seed_base)
        self._bounds = np.cumsum([0] + [e.num_envs for e in self.envs])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)
        self.seed(0)

    def _parts(self) -> Iterable[tuple[VecEnv, slice]]:
        for k, env in enumerate(self.envs):
            yield env, slice(int(self._bounds[k]), int(self._bounds[k + 1]))

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed sub-env i with ``seed_base + 1000 * seed + i`` at the next reset."""
        base = self.seed_base + 1000 * (0 if seed is None else int(seed))
        for env, part in self._parts():
            env.seed(base + part.start)
        self._seeds = [base + i for i in range(self.num_envs)]
        return list(self._seeds)

    def reset(self) -> np.ndarray:
        """Reset every part."""
        obs = [np.asarray(env.reset()) for env in self.envs]
        self.reset_infos = [info for env in self.envs for info in env.reset_infos]
        return np.concatenate(obs)

    def step_async(self, actions: np.ndarray) -> None:
        """Hand each part its actions."""
        for env, part in self._parts():
            env.step_async(actions[part])

    def step_wait(self) -> VecEnvStepReturn:
        """Step every part; the results side by side."""
        results = [env.step_wait() for env in self.envs]
        obs = np.concatenate([np.asarray(r[0]) for r in results])
        rewards = np.concatenate([r[1] for r in results])
        dones = np.concatenate([r[2] for r in results])
        infos = [info for r in results for info in r[3]]
        return obs, rewards, dones, infos

    def close(self) -> None:
        """Close every part."""
        for env in self.envs:
            env.close()

    def _indices(self, indices: int | Iterable[int] | None) -> list[int]:
        return vec_indices(indices, self.num_envs)

    def _locate(self, indices: int | Iterable[int] | None) -> list[tuple[VecEnv, int]]:
        out = []
        for i in self._indices(indices):
            k = int(np.searchsorted(self._bounds, i, side="right")) - 1
            out.append((self.envs[k], i - int(self._bounds[k])))
        return out

    def get_attr(self, attr_name: str, indices: int | Iterable[int] | None = None) -> list[Any]:
        """The attribute of each sub-env (from its part)."""
        return [env.get_attr(attr_name, j)[0] for env, j in self._locate(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: int | Iterable[int] | None = None) -> None:
        """Set an attribute of every sub-env (each part sets it on all its sub-envs)."""
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError("ConcatVecEnv sets attributes of every sub-env at once")
        for env in self.envs:
            env.set_attr(attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: int | Iterable[int] | None = None, **method_kwargs: Any
    ) -> list[Any]:
        """Call a method on every sub-env (each part calls it on all its sub-envs)."""
        if len(self._indices(indices)) != self.num_envs:
            raise ValueError(f"ConcatVecEnv.env_method({method_name!r}) acts on every sub-env at once")
        return [r for env in self.envs for r in env.env_method(method_name, *method_args, **method_kwargs)]

    def env_is_wrapped(self, wrapper_class: type, indices: int | Iterable[int] | None = None) -> list[bool]:
        """Whether each sub-env is wrapped in ``wrapper_class`` (from its part)."""
        return [env.env_is_wrapped(wrapper_class, j)[0] for env, j in self._locate(indices)]


class VecCommandHistory(VecEnvWrapper):
    """Every observation followed by the sub-env's last ``length`` commands sent (oldest first).

    The commands are the actions clipped to [0, u_max], what the env takes (u_R in m/s); a
    sub-env's history is zeros at its reset (the robot at rest), also after an autoreset,
    whose ``terminal_observation`` gets the finished episode's history.  The histories are
    an :class:`omr_gym.history.HistoryBuffer`, as in :class:`~omr_gym.history.CommandHistory`.

    Args:
        venv: the SB3 ``VecEnv`` of ``observation="extended"`` sub-envs (physical actions).
        length: D.
        u_max: the action bound, m/s.
        design: None, or the sub-envs' design constants, shape (N, 3)
            (:func:`omr_gym.history.design_values` of each sub-env's configuration), appended
            as :class:`~omr_gym.history.CommandHistory` does with ``design=True``.
        error_history: K, the past sampling instants whose measured errors follow the
            commands (``CommandHistory(..., error_history=K)``).
    """

    def __init__(
        self, venv: VecEnv, length: int, u_max: float, design: np.ndarray | None = None, error_history: int = 0
    ) -> None:
        space = history_space(venv.observation_space, length, u_max, design is not None, error_history)  # type: ignore[arg-type]
        super().__init__(venv, observation_space=space)
        self.length, self.u_max = int(length), float(u_max)
        self._buffer = HistoryBuffer(venv.num_envs, self.length, self.u_max, design, error_history)

    def reset(self) -> np.ndarray:
        """Reset the env; nothing sent yet."""
        return self._buffer.start(np.asarray(self.venv.reset()))

    def step_async(self, actions: np.ndarray) -> None:
        """Record the commands and pass the actions on."""
        self._buffer.send(np.asarray(actions, dtype=float).reshape(self.num_envs, -1)[:, 0])
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        """Step the env and append the histories."""
        obs, rewards, dones, infos = self.venv.step_wait()
        obs = np.asarray(obs)
        for i in map(int, np.flatnonzero(dones)):
            infos[i]["terminal_observation"] = self._buffer.extend(infos[i]["terminal_observation"], row=i)
        extended = self._buffer.observe(obs)
        if dones.any():
            extended = self._buffer.start(obs, rows=dones)
        return extended, rewards, dones, infos
