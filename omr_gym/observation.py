"""The env's spaces and its observation function, shared by the single and the batched env."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from gymnasium import spaces

from omr_gym.backend import NUMPY, Namespace, Value
from omr_gym.config import ActionScale, EnvConfig, Observation
from omr_gym.dynamics import LawEvaluation
from omr_gym.paths import Path

__all__ = [
    "KAPPA_BOUND",
    "LOOKAHEAD",
    "action_from_speed",
    "action_space",
    "observation_space",
    "observe",
    "speed_from_action",
]

#: Arc lengths ahead of the virtual vehicle, in m, whose curvature the extended observation gives.
LOOKAHEAD = (0.25, 0.5)
#: Bound in 1/m (rad/m) on the extended observation's curvatures and d theta_d / ds.
KAPPA_BOUND = 20.0
#: Bound on the extended observation's largest feasible u_R divided by u_ref.
FEASIBLE_RATIO_BOUND = 5.0
#: The variants with the extended values.
_EXTENDED = (Observation.EXTENDED, Observation.EXTENDED_HISTORY)
#: The observation's dtype as an object: passed by position, the quickest ``np.array`` call.
_FLOAT32 = np.dtype(np.float32)


def observation_space(config: EnvConfig) -> spaces.Box:
    """The float32 observation Box of one env (the env docstring's table).

    ``"extended+history"`` appends the plant's d commands in flight, each in [0, u_max] m/s.
    """
    d = 2.0 * config.max_distance
    low = [-d, -d, -math.pi]
    high = [d, d, math.pi]
    if config.observation in _EXTENDED:
        low += [-1.0, -1.0] + [-KAPPA_BOUND] * 4 + [0.0]
        high += [1.0, 1.0] + [KAPPA_BOUND] * 4 + [FEASIBLE_RATIO_BOUND]
    if config.observation is Observation.EXTENDED_HISTORY:
        delay = config.plant.delay_steps
        low += [0.0] * delay
        high += [config.u_max] * delay
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32))


def action_space(config: EnvConfig) -> spaces.Box:
    """The action Box, float32, shape (1,): u_R in [0, u_max] m/s, or [-1, 1] (``"unit"``)."""
    if config.action_scale is ActionScale.UNIT:
        return spaces.Box(np.float32(-1.0), np.float32(1.0), shape=(1,), dtype=np.float32)
    return spaces.Box(np.float32(0.0), np.float32(config.u_max), shape=(1,), dtype=np.float32)


def speed_from_action(config: EnvConfig, action: Value) -> Value:
    """u_R in m/s for an action already clipped to the action space (floats or arrays)."""
    if config.action_scale is ActionScale.UNIT:
        return (action + 1.0) * (0.5 * config.u_max)
    return action


def action_from_speed(config: EnvConfig, u_R: Value) -> Value:
    """The action that gives u_R m/s (inverse of :func:`speed_from_action`)."""
    if config.action_scale is ActionScale.UNIT:
        return u_R * (2.0 / config.u_max) - 1.0
    return u_R


def observe(
    config: EnvConfig,
    path: Path,
    ev: LawEvaluation,
    theta: Value,
    s: Value,
    u_feasible: Value,
    low: Sequence[float] | np.ndarray,
    high: Sequence[float] | np.ndarray,
    xp: Namespace = NUMPY,
    history: Sequence[float] | np.ndarray | None = None,
) -> np.ndarray:
    """The float32 observation at the state where the law was evaluated.

    Args:
        config: the env's configuration (which variant, u_ref).
        path: the reference path (curvature ahead, extended variant).
        ev: the law evaluated at the state (errors and frame).
        theta: the robot heading in rad.
        s: the virtual vehicle's arc length in m.
        u_feasible: the largest feasible u_R at the state, m/s.
        low: the observation space's lower bounds; the observation is clipped to them so
            that even a terminal observation lies inside the (finite) space.
        high: its upper bounds.
        xp: ``MATH`` for one env (returns shape (n,)), ``NUMPY`` for arrays of shape (N,)
            (returns shape (N, n)).
        history: ``"extended+history"``: the commands in flight in m/s, oldest (acting
            next) first: d floats, or an (N, d) array; None or empty without a delay.
    """
    obs = [ev.x_e, ev.y_e, ev.theta_e]
    if config.observation in _EXTENDED:
        rel = ev.frame.phi - theta
        obs += [
            xp.cos(rel),
            xp.sin(rel),
            ev.frame.kappa,
            *(path.frame(s + d, xp).kappa for d in LOOKAHEAD),
            ev.frame.dtheta_d,
            u_feasible / config.u_ref,
        ]
    if xp.name == "math":
        if history is not None:
            obs += history
        if len(obs) != len(low) or len(low) != len(high):
            raise ValueError(f"{len(obs)} observation values for bounds of length {len(low)} and {len(high)}")
        # min(max(o, lo), hi) with the namespace's maximum and minimum (NaN passes through), so
        # that the single env's compiled stage traces it (omr_gym.kernel); zip's strict check
        # done once above.
        maximum, minimum = xp.maximum, xp.minimum
        return xp.float32([minimum(maximum(o, lo), h) for o, lo, h in zip(obs, low, high)])  # noqa: B905
    values = xp.stack(obs)
    if history is not None and np.shape(history)[-1]:
        values = np.concatenate([values, history], axis=-1)
    np.maximum(values, low, out=values)  # np.clip's result, without its Python wrapper
    return np.minimum(values, high, out=values).astype(np.float32)
