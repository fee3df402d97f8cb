"""Trained Stable-Baselines3 policies as agents: ``PolicyAgent.load("models/ppo_omr.zip")``.

The zip is an ordinary SB3 PPO save (``PPO.load`` reads it) with one extra member,
``omr_gym.json``: the observation variant the policy was trained on (``"errors"``,
``"extended"`` or ``"extended+history"``, with its history length), whether it acts through
the wheel-limit guard, the algorithm, u_max, the perturbation it was trained under and the
training arguments (:func:`save_policy` writes it).  Callers build the env with
``agent.make_env(...)`` (or ``observation=agent.env_observation`` and ``agent.wrap_env``;
``agent.check_env(env)`` says when they did not).

A ``"extended+history"`` policy with history length D observes the extended observation
followed by the last D commands sent (:class:`omr_gym.history.CommandHistory`): for a plant
delay d <= D the last d of them are in flight.  It was trained over several delays
(domain randomisation), so its env may have any delay up to D (a longer one runs with a
UserWarning: the policy then sees only the last D commands in flight, outside what it was
trained for, as a robustness sweep asks); :meth:`PolicyAgent.wrap_env`
adds the history to an ``"extended"`` env, and an env whose own ``"extended+history"``
holds exactly D commands (delay D) is accepted as it is.  A policy whose metadata records
``design_context`` also observes the plant's three design constants after the commands
(delay, motor time constant, battery sag range: :func:`omr_gym.history.design_values`);
its env is always ``CommandHistory(env, D, design=True)``.

Before the model is built, :meth:`PolicyAgent.load` reads the zip's SB3 ``data`` member and
refuses, with one ``ValueError`` naming the mismatch, an algorithm it cannot run (see
:data:`agents.loading.ALGORITHMS`), an observation space that is not a 1-D Box of 3 (``"errors"``), 10
(``"extended"``) or 10 + D (``"extended+history"``, 1 <= D <= 20, D the metadata's
``history_length`` when it records one; 13 + D with ``design_context``) values, and an action space that is not
``Box(0, u_max, (1,))`` or ``Box(-1, 1, (1,))``.  A plain SB3 zip (``model.save()``, a
``CheckpointCallback`` checkpoint) has no ``omr_gym.json``: its variant is read off its
observation space (3 values ``"errors"``, 10 ``"extended"``, more ``"extended+history"``; pass
``observation=`` to say it), its action scale off its action space, and its guard is off.
The zip cannot record observation normalisation (``VecNormalize``): a policy trained behind
it acts on other inputs.

The algorithms are Stable-Baselines3's PPO, A2C, SAC, TD3 and DDPG and, with sb3-contrib
installed, TRPO, TQC, CrossQ, ARS and RecurrentPPO (:data:`agents.loading.ALGORITHMS`).
Acting is deterministic: the Gaussian policy's mean action, clipped to [0, u_max].  For the
MLP policies (all but CrossQ, ARS and RecurrentPPO) the forward pass runs in NumPy on weights
copied out of the torch policy (the same MLP; they agree to float32 round-off, checked when
the agent is built), because a torch call costs far more than the network itself for one
observation; the others act through the library's ``model.predict``.  A recurrent policy
(RecurrentPPO) carries its LSTM state from one :meth:`PolicyAgent.act` to the next and starts
afresh at :meth:`PolicyAgent.reset` (the rollout calls it at every episode start).

The guard (on by default when the model's metadata says so) is
:func:`omr_gym.guard.guard_speed`: u_R = min(action, (1 - GUARD_MARGIN) x the largest
feasible u_R at the current state, ``info["max_feasible_speed"]``), so that the commanded
wheels stay within q_max also after the float32 cast of the action.  The MPC expert applies
the same last guard to its own solution.  ``guard=False`` gives the raw network, which is
trained to respect the wheel limit by itself (labels kept a margin inside it,
docs/training.md), so that the guard is a safety net and not what meets the limit.

This module holds the agent and :func:`save_policy`; the zip's members are read and written
by :mod:`agents.model_files`, checked before a model is built by :mod:`agents.loading`
(which also holds :func:`history_spec`, re-exported here), and the network runs in
:mod:`agents.mlp`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from agents.loading import (
    DEFAULT_U_MAX,
    HISTORY,
    Algorithm,
    action_scale_of,
    algorithm_of_model,
    check_model_spaces,
    design_flag,
    error_history_of,
    history_length,
    history_spec,
    inspect_zip,
    model_stamp,
    observation_size,
    observation_variant,
)
from agents.mlp import forward
from agents.model_files import replace_atomically, write_metadata
from omr_gym import ENV_ID
from omr_gym.backend import MATH
from omr_gym.guard import guard_speed
from omr_gym.history import CommandHistory
from omr_gym.rollout import check_action_space
from omr_gym.validation import boolean, positive_float

__all__ = ["PolicyAgent", "history_spec", "save_policy"]

_GUARD_KEY = "max_feasible_speed"


# --------------------------------------------------------------------------- saving


def save_policy(model: Any, zip_path: str | Path, observation: str, guard: bool, **metadata: Any) -> Path:
    """``model.save`` plus the ``omr_gym.json`` member that :meth:`PolicyAgent.load` reads.

    The model is saved and stamped under a unique temporary name in the destination folder,
    then moved onto ``zip_path`` in one step, so a reader never sees a half-written zip.

    Args:
        model: The SB3 model (an algorithm of :data:`agents.loading.ALGORITHMS`).
        zip_path: Where to write the zip (``.zip`` is not appended; the folder is created).
        observation: The env's observation variant, ``"errors"``, ``"extended"`` or
            ``"extended+history"`` (its history length D, from the model's observation space,
            is recorded as ``history_length``).
        guard: Whether :class:`PolicyAgent` applies the wheel-limit guard by default.
        **metadata: More JSON-serialisable entries (training arguments, stage, timesteps,
            ``perturbation``: what the policy was trained under, ...).

    Returns:
        ``zip_path`` as a Path.

    Raises:
        ValueError: A bad ``observation`` or ``guard``, a model whose spaces do not fit the
            env's (as in :meth:`PolicyAgent.load`), or an entry of ``metadata`` that contradicts
            the recorded ``env_id``, ``algorithm``, ``u_max`` or ``history_length``.
    """
    observation = observation_variant(observation)
    guard = boolean("guard", guard)
    check_model_spaces(model, observation)
    full = {**metadata, **model_stamp(model, metadata, observation), "observation": observation, "guard": guard}
    zip_path = Path(zip_path)
    zip_path.parent.mkdir(parents=True, exist_ok=True)

    def fill(tmp: Path) -> None:
        model.save(str(tmp))
        write_metadata(tmp, full)

    replace_atomically(zip_path, fill, suffix=".zip")
    return zip_path


def _guard_limit(info: Any) -> float:
    """``info["max_feasible_speed"]`` as a float, or ValueError unless it is a finite positive number."""
    if not isinstance(info, Mapping) or _GUARD_KEY not in info:
        raise ValueError(f'the guard needs info["{_GUARD_KEY}"] (the info of {ENV_ID}); it is missing')
    return positive_float(f'info["{_GUARD_KEY}"]', info[_GUARD_KEY])


def _first_sub_env(env: Any) -> Any:
    """The first sub-env of a Gymnasium or SB3 vector env (through their wrappers), or None."""
    seen = 0
    while env is not None and seen < 64:
        envs = getattr(env, "envs", None)
        if isinstance(envs, list | tuple) and envs:
            return envs[0]
        env = getattr(env, "venv", None) or getattr(env, "env", None)
        seen += 1
    return None


# --------------------------------------------------------------------------- the agent


class PolicyAgent:
    """A trained policy choosing u_R in m/s from the observation (see the module docstring).

    Attributes:
        model: The SB3 model.
        observation: The env's observation variant the policy takes, ``"errors"``, ``"extended"``
            or ``"extended+history"``.
        history_length: D, the commands sent that an ``"extended+history"`` policy observes
            (0 for the other variants).
        design_context: Whether it also observes the plant's design constants (the
            metadata's ``design_context``).
        guard: Whether :meth:`act` applies the wheel-limit guard.
        metadata: The zip's ``omr_gym.json`` (empty for a plain SB3 zip or a live model).
        u_min: Lower bound of the action, m/s (0).
        u_max: Upper bound of the action, m/s.
        action_scale: The policy's action space, ``"physical"`` (u_R in [0, u_max] m/s) or
            ``"unit"`` ([-1, 1] onto [0, u_max]); :meth:`act` returns u_R in m/s either way, and
            :func:`omr_gym.rollout` maps it onto the env's action whatever that env's scale.
    """

    def __init__(
        self,
        model: Any,
        observation: str = "errors",
        guard: bool = False,
        metadata: dict[str, Any] | None = None,
        *,
        u_max: float | None = None,
    ) -> None:
        """Wrap a live SB3 model.

        Args:
            model: An SB3 model of an algorithm in :data:`agents.loading.ALGORITHMS`.
            observation: The observation variant it was trained on.
            guard: Whether :meth:`act` applies the wheel-limit guard.
            metadata: The zip's metadata, kept on the agent (its ``u_max`` is checked).
            u_max: The env's u_max in m/s; default the metadata's, else :data:`DEFAULT_U_MAX`.

        Raises:
            ValueError: An unsupported algorithm, spaces that do not fit the env, a bad
                argument, or a NumPy copy of the network that disagrees with the library's.
        """
        self.metadata = dict(metadata or {})
        algorithm = algorithm_of_model(model)
        if u_max is None:
            u_max = self.metadata.get("u_max", DEFAULT_U_MAX)
        self.u_max = positive_float("u_max", u_max)
        self.u_min = 0.0
        self.observation = observation_variant(observation)
        check_model_spaces(model, self.observation)
        self.action_scale = action_scale_of(model.action_space, self.u_max)
        self._n_obs = observation_size(model.observation_space)
        self.design_context = design_flag(self.metadata, self.observation)
        self.error_history = error_history_of(self.metadata, self.observation)
        self.history_length = (
            history_length(self._n_obs, self.design_context, self.error_history) if self.observation == HISTORY else 0
        )
        self.guard = boolean("guard", guard)
        self.model = model
        self._squashed = algorithm.squashed
        self._low = float(model.action_space.low[0])
        self._high = float(model.action_space.high[0])
        self.recurrent = algorithm.recurrent
        self._state: Any = None  # a recurrent policy's state in the episode (None: its start)
        self._layers = algorithm.layers(model) if algorithm.layers is not None else None
        self._check_layers(algorithm)

    def _check_layers(self, algorithm: Algorithm) -> None:
        """The weights are finite, and the NumPy layers reproduce the library's deterministic action."""
        if self._layers is None:
            if not all(bool(p.isfinite().all()) for p in self.model.policy.parameters()):
                raise ValueError("the policy's weights are not all finite")
            return
        if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b, _ in self._layers):
            raise ValueError("the policy's weights are not all finite")
        assert algorithm.reference is not None, "an algorithm with NumPy layers has a reference"
        space = self.model.observation_space  # probe the whole box the env observes
        low, high = np.maximum(space.low, -10.0), np.minimum(space.high, 10.0)
        probe = np.random.default_rng(0).uniform(low, high, (8, self._n_obs))
        ours = forward(self._layers, probe).reshape(8, -1)
        theirs = np.asarray(algorithm.reference(self.model, probe), dtype=float).reshape(8, -1)
        if ours.shape != theirs.shape or not np.allclose(ours, theirs, rtol=1e-4, atol=1e-5):
            raise ValueError(
                "the NumPy copy of the policy network does not reproduce the library's deterministic actions"
            )

    @classmethod
    def load(
        cls,
        zip_path: str | Path,
        guard: bool | None = None,
        *,
        observation: str | None = None,
        u_max: float | None = None,
        env: Any = None,
        design_context: bool | None = None,
    ) -> PolicyAgent:
        """Load an SB3 zip saved by :func:`save_policy`, or a plain SB3 save.

        The zip's algorithm and spaces are checked before the model is built.

        Args:
            zip_path: The zip.
            guard: Apply the wheel-limit guard; None takes the metadata's choice (off for a plain zip).
            observation: ``"errors"``, ``"extended"`` or ``"extended+history"``; None takes the
                metadata's, else (a plain zip) the one its observation space's size gives.
            u_max: The env's u_max in m/s; None takes the metadata's, else :data:`DEFAULT_U_MAX`.
            env: If given, :meth:`check_env` checks the policy against it.
            design_context: Whether an ``"extended+history"`` policy also observes the design
                constants; None takes the metadata's (False if it has none). A plain zip
                whose size fits both readings must say.

        Returns:
            The agent.

        Raises:
            FileNotFoundError: No file at ``zip_path``.
            ValueError: One message naming what does not match (module docstring).
        """
        zip_path = Path(zip_path)
        try:
            checked = inspect_zip(zip_path, observation, guard, u_max, design_context)
        except ValueError as e:
            raise ValueError(f"{zip_path}: {e}") from e
        model = checked.algorithm.load(zip_path)
        agent = cls(model, checked.observation, checked.guard, checked.metadata, u_max=checked.u_max)
        if env is not None:
            agent.check_env(env)
        return agent

    @property
    def perturbation(self) -> Any:
        """The perturbation the policy was trained under (the metadata's ``perturbation``), or None."""
        return self.metadata.get("perturbation")

    @property
    def env_observation(self) -> str:
        """The ``observation=`` to build the env with; :meth:`wrap_env` then adds the history."""
        return "extended" if self.observation == HISTORY else self.observation

    def wrap_env(self, env: Any) -> Any:
        """``env`` (built with ``observation=agent.env_observation``) as the policy observes it.

        An ``"extended+history"`` policy gets :class:`omr_gym.history.CommandHistory` with its
        history length D (a delay over D warns); other policies take ``env`` as it is.

        Raises:
            ValueError: The env's observation variant or delay does not fit.
        """
        if self.observation != HISTORY:
            return env
        return CommandHistory(env, self.history_length, self.design_context, self.error_history)

    def make_env(self, **kwargs: Any) -> Any:
        """``gym.make(ENV_ID, observation=agent.env_observation, **kwargs)`` through :meth:`wrap_env`.

        Args:
            **kwargs: The env's other arguments (``path``, ``perturbation``, ``max_episode_steps``, ...).
        """
        import gymnasium as gym

        if "observation" in kwargs:
            raise ValueError("make_env builds the env with the policy's own observation; do not pass observation=")
        return self.wrap_env(gym.make(ENV_ID, observation=self.env_observation, **kwargs))

    def check_env(self, env: Any) -> None:
        """Check that ``env`` gives the observation the policy takes and accepts its actions.

        An ``"extended+history"`` policy needs the last D commands sent: a
        :class:`~omr_gym.history.CommandHistory` of length D in the wrapper chain (any delay
        up to D), or an env whose own ``"extended+history"`` has exactly D commands (delay D).

        Args:
            env: A Gymnasium env (wrapped or not) or vector env (its single-env spaces are used).

        Raises:
            ValueError: Naming the mismatch and how to build the env instead.
        """
        obs_space = getattr(env, "single_observation_space", env.observation_space)
        act_space = getattr(env, "single_action_space", env.action_space)
        spec_id = getattr(getattr(env, "spec", None), "id", None)
        if spec_id is not None and spec_id != self.metadata.get("env_id", ENV_ID):
            raise ValueError(f"the policy was trained on {self.metadata.get('env_id', ENV_ID)}, not {spec_id}")
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"the env's observation space is {obs_space}, not a 1-D Box")
        if int(obs_space.shape[0]) != self._n_obs:
            how = "agent.make_env(...)" if self.observation == HISTORY else f"observation={self.observation!r}"
            raise ValueError(
                f"the policy expects the {self.observation!r} observation ({self._n_obs} values) but the env gives "
                f"{obs_space.shape[0]}: build the env with {how}"
            )
        if self.observation == HISTORY:
            single = _first_sub_env(env) if hasattr(env, "num_envs") else env
            if single is not None:  # a vector env whose sub-envs live elsewhere: the size was checked
                self._check_history_env(single)
        if not hasattr(env, "num_envs") and hasattr(env, "unwrapped"):
            check_action_space(env)
        hint = f"(the policy's): build the env with u_max={self.u_max:g}"
        if action_scale_of(act_space, self.u_max, source="the env's", hint=hint) == "unit":
            config = getattr(getattr(env, "unwrapped", env), "config", None)
            env_u_max = getattr(config, "u_max", self.u_max)
            if not math.isclose(float(env_u_max), self.u_max, rel_tol=1e-6):
                raise ValueError(f"the env's u_max is {env_u_max:g} m/s, not {self.u_max:g} {hint}")

    def _check_history_env(self, env: Any) -> None:  # one env (check_env finds a vector env's first)
        """The env's observation ends with the last D commands sent (:meth:`check_env`)."""
        inner = env
        while inner is not None:
            if isinstance(inner, CommandHistory):
                if inner.design != self.design_context:
                    raise ValueError(
                        f"the env's CommandHistory has design={inner.design}; the policy takes "
                        f"design={self.design_context}: build the env with agent.make_env(...)"
                    )
                if inner.error_history != self.error_history:
                    raise ValueError(
                        f"the env's CommandHistory holds the errors of {inner.error_history} past instants; the "
                        f"policy takes {self.error_history}: build the env with agent.make_env(...)"
                    )
                if inner.length != self.history_length:
                    raise ValueError(
                        f"the env's CommandHistory holds {inner.length} commands; the policy takes "
                        f"{self.history_length}"
                    )
                return
            inner = getattr(inner, "env", None)
        config = getattr(getattr(env, "unwrapped", env), "config", None)
        variant = getattr(getattr(config, "observation", None), "value", None)
        delay = getattr(getattr(config, "plant", None), "delay_steps", None)
        if self.design_context or variant != HISTORY or delay != self.history_length:
            raise ValueError(
                f"the policy observes the last {self.history_length} commands sent; the env gives "
                f"observation={variant!r} with a delay of {delay} steps: build it with agent.make_env(...) "
                f"(observation='extended' and omr_gym.history.CommandHistory(env, {self.history_length}, "
                f"design={self.design_context}))"
            )

    def reset(self) -> None:
        """Start an episode: a recurrent policy's state goes back to the start's (others have no memory)."""
        self._state = None

    def action(self, observation: np.ndarray) -> float:
        """The deterministic action, clipped to the action space, without the guard.

        A recurrent policy's call is a step of its episode: its state moves on.

        Args:
            observation: One observation of shape (n,), finite real numbers.

        Returns:
            u_R in m/s.

        Raises:
            ValueError: A wrong shape, a non-finite, boolean or non-numeric entry.
        """
        obs = self._check_observation(observation)
        if self._layers is None:
            out = self._predict(obs)
        else:
            out = float(forward(self._layers, obs)[0])
            if self._squashed:  # tanh's [-1, 1] onto the action space, as SB3's unscale_action
                out = self._low + 0.5 * (out + 1.0) * (self._high - self._low)
        action = min(max(out, self._low), self._high)
        if self.action_scale == "unit":
            action = (action + 1.0) * (0.5 * self.u_max)
        return min(max(action, self.u_min), self.u_max)

    def _predict(self, obs: np.ndarray) -> float:
        """The library's deterministic action; a recurrent policy carries its state to the next call."""
        if not self.recurrent:
            action, _ = self.model.predict(obs.astype(np.float32), deterministic=True)
            return float(np.asarray(action).reshape(-1)[0])
        start = np.array([self._state is None])
        action, self._state = self.model.predict(
            obs.astype(np.float32), state=self._state, episode_start=start, deterministic=True
        )
        return float(np.asarray(action).reshape(-1)[0])

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> float:
        """u_R in m/s for the env's observation and info, through the guard if it is on.

        Args:
            observation: One observation of shape (n,).
            info: The env's info; the guard reads ``info["max_feasible_speed"]``.

        Returns:
            u_R in m/s, within ``(1 - GUARD_MARGIN) * info["max_feasible_speed"]`` if guarded.

        Raises:
            ValueError: A bad observation (:meth:`action`), or with the guard on a missing or
                non-finite, non-positive or non-numeric ``info["max_feasible_speed"]``.
        """
        u = self.action(observation)
        if self.guard:
            u = float(guard_speed(u, _guard_limit(info), MATH))
        return u

    def _check_observation(self, observation: Any) -> np.ndarray:
        if isinstance(observation, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in observation):
            raise ValueError(f"the observation holds a boolean, not a number: {observation!r}")
        raw = np.asarray(observation)
        if raw.dtype.kind not in "fiu":
            raise ValueError(f"the observation must hold real numbers, got dtype {raw.dtype}")
        if raw.shape != (self._n_obs,):
            raise ValueError(
                f"the observation has shape {raw.shape}, but the {self.observation!r} policy takes ({self._n_obs},)"
            )
        obs = raw.astype(float)
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"the observation is not finite: {observation!r}")
        return obs
