"""The last commands sent, as an observation of fixed length whatever the delay.

``observation="extended+history"`` gives the extended observation followed by the d commands
in flight, so its length depends on the plant's delay d.  A policy trained over several
delays (domain randomisation over ``perturbation_scale``, whose delay rounds to whole
steps) needs one length: :class:`CommandHistory` gives the extended observation followed
by the **last D commands sent** (u_R in m/s, oldest first, zeros at reset), for a fixed D
at least the env's delay.  Of those D commands the last d are still in flight (the oldest
of them acts next) and the D - d before them have acted; for d = D it is exactly the env's
own ``"extended+history"`` observation (``tests/test_ppo_dr.py``).  The commands are read
from ``info["action"]``, the u_R the env took (clipped to the action space), which is what
it queues.

:func:`append_history` is the same for a batch (the training harness's vector wrapper), and
:class:`HistoryBuffer` keeps the histories of a batch of envs for every wrapper that builds
this observation (the single env's, the training harness's vector env and its validation).

``error_history=K`` appends, after the commands, the **measured tracking errors (x_e, y_e,
theta_e) of the last K sampling instants before the current one** (oldest first; at reset
the start's errors, the robot having stood there at rest).  With the commands they show how
the robot answered them: the memory a policy needs to estimate what differs from episode
to episode (the traction, the battery's limit) and to see through the measurement noise.

``design=True`` appends, after the commands and errors, the :data:`DESIGN_SIZE` design constants of the
plant (:func:`design_values`): the delay d in steps, the motor time constant tau in sampling
periods and the battery's sag range.  They are what the robot's designers know before any
episode (the numbers the robust MPC plans with, nothing drawn per episode), so a policy
trained over several perturbation scales can tell the nominal robot (all three 0) from a
perturbed one instead of keeping one margin for all of them.
"""

from __future__ import annotations

import warnings
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from omr_gym.config import EnvConfig, Observation
from omr_gym.perturbation import MAX_DELAY_STEPS
from omr_gym.validation import boolean, non_negative_int, positive_int

__all__ = [
    "DESIGN_SIZE",
    "ERROR_SIZE",
    "EXTENDED_SIZE",
    "MAX_ERROR_HISTORY",
    "TAU_BOUND",
    "CommandHistory",
    "HistoryBuffer",
    "append_history",
    "check_error_history",
    "check_history_length",
    "design_values",
    "history_space",
]

#: Design constants a ``design=True`` history appends: d (steps), tau / Delta, battery sag.
DESIGN_SIZE = 3
#: Bound on tau / Delta in the observation space (1 s at the paper's 0.05 s).
TAU_BOUND = 20.0
#: Values of the extended observation, which the history follows.
EXTENDED_SIZE = 10
#: Values of one past sampling instant in an error history: (x_e, y_e, theta_e).
ERROR_SIZE = 3
#: The longest error history, in sampling instants (1 s at the paper's 0.05 s).
MAX_ERROR_HISTORY = 20


def check_error_history(length: Any, name: str = "error_history") -> int:
    """``length`` (K, the past sampling instants whose errors are observed) as an int in [0, MAX_ERROR_HISTORY].

    Raises:
        ValueError: Not a whole number in that range (booleans refused), naming ``name``.
    """
    k = non_negative_int(name, length)
    if k > MAX_ERROR_HISTORY:
        raise ValueError(f"{name} must be at most {MAX_ERROR_HISTORY} sampling instants, got {k}")
    return k


def check_history_length(length: Any, delay: int) -> int:
    """``length`` as an int in [1, MAX_DELAY_STEPS]; a UserWarning when it is shorter than ``delay``.

    Args:
        length: D, the number of commands the observation holds.
        delay: the env's delay d in steps.
    """
    d = positive_int("history length", length)
    if d > MAX_DELAY_STEPS:
        raise ValueError(f"the history length must be at most {MAX_DELAY_STEPS}, got {d}")
    if d < delay:  # allowed (a robustness sweep goes past the training delays), but said
        warnings.warn(
            f"the history of {d} commands is shorter than the env's delay of {delay} steps: "
            f"the policy sees only the last {d} of the {delay} commands in flight",
            UserWarning,
            stacklevel=3,
        )
    return d


def design_values(config: EnvConfig) -> np.ndarray:
    """The plant's design constants (d, tau / Delta, battery sag) of an env's configuration, float32.

    Args:
        config: the env's :class:`~omr_gym.config.EnvConfig` (its ``plant`` and ``dt``).

    Raises:
        ValueError: tau / Delta above :data:`TAU_BOUND`.
    """
    plant = config.plant
    tau = plant.motor_time_constant / config.dt
    if tau > TAU_BOUND:
        raise ValueError(
            f"the design observation bounds the motor time constant by {TAU_BOUND:g} sampling periods; "
            f"got {plant.motor_time_constant:g} s at Delta = {config.dt:g} s"
        )
    return np.array([plant.delay_steps, tau, plant.battery_sag], np.float32)


def history_space(
    base: spaces.Box, length: int, u_max: float, design: bool = False, error_history: int = 0
) -> spaces.Box:
    """``base`` (the extended Box), ``length`` commands in [0, u_max], K past errors, the design constants."""
    low = [base.low, np.zeros(length, np.float32), np.tile(base.low[:ERROR_SIZE], error_history)]
    high = [base.high, np.full(length, u_max, np.float32), np.tile(base.high[:ERROR_SIZE], error_history)]
    if design:
        low.append(np.zeros(DESIGN_SIZE, np.float32))
        high.append(np.array([MAX_DELAY_STEPS, TAU_BOUND, 1.0], np.float32))
    return spaces.Box(np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32))


def append_history(
    obs: Any, history: np.ndarray, design: np.ndarray | None = None, errors: np.ndarray | None = None
) -> np.ndarray:
    """One observation (n,), its commands (D,), past errors (3K,) and design constants (3,); or a batch of each."""
    parts = [np.asarray(obs, np.float32), np.asarray(history, np.float32)]
    if errors is not None:
        parts.append(np.asarray(errors, np.float32))
    if design is not None:
        parts.append(np.asarray(design, np.float32))
    return np.concatenate(parts, axis=-1)


class HistoryBuffer:
    """The last D commands sent and the last K measured errors of N envs (module docstring).

    Use: :meth:`start` with the observations of a reset, then per step :meth:`send` with the
    commands (before or after the env's step, before :meth:`observe`) and :meth:`observe` with
    the new observations, which returns them extended.  :meth:`start` with ``rows`` restarts
    those envs only (an autoreset).

    Args:
        n: N, the envs.
        length: D, the commands sent.
        u_max: the action bound in m/s; the commands are clipped to [0, u_max], what the env takes.
        design: None, or the envs' design constants, shape (N, 3) (:func:`design_values`).
        error_history: K, the past sampling instants whose errors are kept (0: none).
    """

    def __init__(
        self, n: int, length: int, u_max: float, design: np.ndarray | None = None, error_history: int = 0
    ) -> None:
        self.n, self.length, self.u_max = int(n), int(length), float(u_max)
        self.error_history = check_error_history(error_history)
        self.design = None if design is None else np.asarray(design, np.float32)
        if self.design is not None and self.design.shape != (self.n, DESIGN_SIZE):
            raise ValueError(f"the design constants must have shape ({self.n}, {DESIGN_SIZE}), got {self.design.shape}")
        self.sent = np.zeros((self.n, self.length))
        self.errors = np.zeros((self.n, ERROR_SIZE * self.error_history))
        self._current = np.zeros((self.n, ERROR_SIZE))

    def start(self, obs: np.ndarray, rows: Any = None) -> np.ndarray:
        """Restart ``rows`` (all by default) at the observations ``obs`` (N, n): nothing sent; returns them extended."""
        obs = np.asarray(obs)
        where = slice(None) if rows is None else rows
        self.sent[where] = 0.0
        self._current[where] = obs[where, :ERROR_SIZE]
        if self.error_history:
            self.errors[where] = np.tile(obs[where, :ERROR_SIZE], self.error_history)
        return self.extend(obs)

    def send(self, u: np.ndarray) -> None:
        """The commands (N,) sent at this step: the oldest command and errors drop out."""
        u = np.clip(np.asarray(u, dtype=float).reshape(self.n), 0.0, self.u_max)
        self.sent = np.concatenate([self.sent[:, 1:], u[:, None]], axis=1)
        if self.error_history:
            self.errors = np.concatenate([self.errors[:, ERROR_SIZE:], self._current], axis=1)

    def observe(self, obs: np.ndarray) -> np.ndarray:
        """The observations (N, n) after the step, extended; their errors become the current ones."""
        obs = np.asarray(obs)
        self._current = np.array(obs[:, :ERROR_SIZE], dtype=float)
        return self.extend(obs)

    def extend(self, obs: np.ndarray, row: int | None = None) -> np.ndarray:
        """``obs`` (N, n) with the histories, or one observation (n,) with row ``row``'s."""
        if row is None:
            return append_history(obs, self.sent, self.design, self.errors if self.error_history else None)
        design = None if self.design is None else self.design[row]
        return append_history(obs, self.sent[row], design, self.errors[row] if self.error_history else None)


class CommandHistory(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The extended observation plus the last ``length`` commands sent (module docstring).

    Args:
        env: an ``OMRPathFollow-v0`` env with ``observation="extended"``.
        length: D (at least 1); shorter than the env's delay warns.
        design: also append the plant's design constants (:func:`design_values`).
        error_history: K, also append the measured errors of the last K sampling instants
            (0 to :data:`MAX_ERROR_HISTORY`; 0: none).

    Raises:
        ValueError: another observation variant, a bad D or K or a non-boolean ``design``.
    """

    def __init__(self, env: gym.Env, length: int, design: bool = False, error_history: int = 0) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, length=length, design=design, error_history=error_history)
        super().__init__(env)
        cfg = env.unwrapped.config  # type: ignore[attr-defined]
        if cfg.observation is not Observation.EXTENDED:
            raise ValueError(
                f"CommandHistory appends the commands to the extended observation; the env gives "
                f"{cfg.observation.value!r}: build it with observation='extended'"
            )
        size = env.observation_space.shape[0] if env.observation_space.shape else None
        if size != EXTENDED_SIZE:
            raise ValueError(
                f"CommandHistory appends the commands to the extended observation ({EXTENDED_SIZE} values); the "
                f"wrapped env gives {size} (a CommandHistory inside another?): wrap the extended env once"
            )
        self.length = check_history_length(length, cfg.plant.delay_steps)
        self.design = boolean("CommandHistory's design", design)
        self.error_history = check_error_history(error_history)
        self.u_max = float(cfg.u_max)
        self.observation_space = history_space(
            env.observation_space,  # type: ignore[arg-type]
            self.length,
            self.u_max,
            self.design,
            self.error_history,
        )
        design_row = design_values(cfg)[None, :] if self.design else None
        self._buffer = HistoryBuffer(1, self.length, self.u_max, design_row, self.error_history)

    @property
    def sent(self) -> np.ndarray:
        """The last D commands sent, oldest first (a copy)."""
        return self._buffer.sent[0].copy()

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; nothing has been sent (zeros: the robot at rest)."""
        obs, info = self.env.reset(**kwargs)
        return self._buffer.start(obs[None, :])[0], info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and append the u_R it took (``info["action"]``) to the commands sent."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._buffer.send(np.array([float(info["action"])]))
        return self._buffer.observe(obs[None, :])[0], reward, terminated, truncated, info
