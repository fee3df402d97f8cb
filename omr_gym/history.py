"""The last commands sent, as an observation of fixed length whatever the delay.

``observation="extended+history"`` gives the extended observation followed by the d commands
in flight, so its length depends on the plant's delay d.  A policy trained over several
delays (domain randomisation over ``perturbation_scale``, whose delay rounds to whole
steps) needs one length: :class:`CommandHistory` gives the extended observation followed
by the **last D commands sent** (u_R in m/s, oldest first, zeros at reset), for a fixed D
at least the env's delay.  Of those D commands the last d are still in flight (the oldest
of them acts next) and the D - d before them have acted; for d = D it is exactly the env's
own ``"extended+history"`` observation (``tests/test_history.py``).  The commands are read
from ``info["action"]``, the u_R the env took (clipped to the action space), which is what
it queues.

:func:`append_history` is the same for a batch (the training harness's vector wrapper).

``design=True`` appends, after the commands, the :data:`DESIGN_SIZE` design constants of the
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
from omr_gym.validation import boolean, positive_int

__all__ = [
    "DESIGN_SIZE",
    "EXTENDED_SIZE",
    "TAU_BOUND",
    "CommandHistory",
    "append_history",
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


def history_space(base: spaces.Box, length: int, u_max: float, design: bool = False) -> spaces.Box:
    """``base`` (the extended observation's Box), ``length`` commands in [0, u_max], the design constants."""
    low = [base.low, np.zeros(length, np.float32)]
    high = [base.high, np.full(length, u_max, np.float32)]
    if design:
        low.append(np.zeros(DESIGN_SIZE, np.float32))
        high.append(np.array([MAX_DELAY_STEPS, TAU_BOUND, 1.0], np.float32))
    return spaces.Box(np.concatenate(low).astype(np.float32), np.concatenate(high).astype(np.float32))


def append_history(obs: Any, history: np.ndarray, design: np.ndarray | None = None) -> np.ndarray:
    """One observation (n,), its commands (D,) and design constants (3,); or a batch: (N, n), (N, D), (N, 3)."""
    parts = [np.asarray(obs, np.float32), np.asarray(history, np.float32)]
    if design is not None:
        parts.append(np.asarray(design, np.float32))
    return np.concatenate(parts, axis=-1)


class CommandHistory(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """The extended observation plus the last ``length`` commands sent (module docstring).

    Args:
        env: an ``OMRPathFollow-v0`` env with ``observation="extended"``.
        length: D (at least 1); shorter than the env's delay warns.
        design: also append the plant's design constants (:func:`design_values`).

    Raises:
        ValueError: another observation variant, a bad D or a non-boolean ``design``.
    """

    def __init__(self, env: gym.Env, length: int, design: bool = False) -> None:
        gym.utils.RecordConstructorArgs.__init__(self, length=length, design=design)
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
        self._design = design_values(cfg) if self.design else None
        self.u_max = float(cfg.u_max)
        self.observation_space = history_space(env.observation_space, self.length, self.u_max, self.design)  # type: ignore[arg-type]
        self._sent = np.zeros(self.length)

    @property
    def sent(self) -> np.ndarray:
        """The last D commands sent, oldest first (a copy)."""
        return self._sent.copy()

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset the env; nothing has been sent (zeros: the robot at rest)."""
        obs, info = self.env.reset(**kwargs)
        self._sent = np.zeros(self.length)
        return append_history(obs, self._sent, self._design), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and append the u_R it took (``info["action"]``) to the commands sent."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._sent = np.append(self._sent[1:], min(max(float(info["action"]), 0.0), self.u_max))
        return append_history(obs, self._sent, self._design), reward, terminated, truncated, info
