"""Wheel-speed saturation strategies (paper Section 4.2-4.4).

Each strategy maps commanded wheel speeds q (..., 3) in m/s to applied ones.  The robot
moves with the applied speeds; the virtual vehicle keeps the commanded u_R
(docs/reproduction.md, "Commanded versus applied"), which is why clamping and scaling degrade tracking.

Task prioritizing (TP) rule, for a share p in [0, 1] of the capacity q_max
---------------------------------------------------------------------------
Split q = q_t + q_r into its translational part q_t = J_t (u, v) and its rotational part
q_r = L_w omega (1, 1, 1) (Eq. 5).  If max|q_i| <= q_max nothing changes.  Otherwise:

1. Translation first, up to its guaranteed share: alpha0 = min(1, p q_max / max|q_t|).
2. Rotation gets what is left: beta = the largest beta in [0, 1] with
   |alpha0 q_t,i + beta q_r| <= q_max for every wheel.  beta = 0 is feasible because
   |alpha0 q_t,i| <= p q_max <= q_max, and each wheel's condition is an interval in beta,
   so beta = clip(min_i (q_max - sign(q_r) alpha0 q_t,i) / |q_r|, 0, 1).
3. Left-over capacity goes back to translation: alpha = the largest alpha in [alpha0, 1]
   with |alpha q_t,i + beta q_r| <= q_max for every wheel, which alpha0 satisfies (step 2),
   so alpha = min(1, min_{i: q_t,i != 0} (q_max - sign(q_t,i) beta q_r) / |q_t,i|).

Applied: alpha q_t + beta q_r.  Every step keeps all wheels within [-q_max, q_max], so the
result never exceeds the limit; the direction of translation and the sign of rotation are
kept (alpha, beta >= 0).  p = 0 gives rotation priority, p = 1 full translation priority.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

from omr_gym.choices import Choice
from omr_gym.robot import RobotParams, wheels_to_body_matrix
from omr_gym.validation import unit_interval

__all__ = ["Saturation", "clip", "priority", "saturate", "saturation_function", "scale"]


class Saturation(Choice):
    """Named strategies; the value is the string accepted by the env."""

    NONE = "none"  # NC: no limit (reference only, violates q_max)
    CLIP = "clip"  # VC, Eq. 13: per-wheel clamp, what a motor driver does
    SCALE = "scale"  # VS, Algorithm 1: uniform scaling of all three wheels
    PRIORITY = "priority"  # TP, Section 4.4: translation keeps a minimum share


def clip(q: np.ndarray, q_max: float) -> np.ndarray:
    """VC (Eq. 13): clamp each wheel to [-q_max, q_max]."""
    return np.minimum(np.maximum(q, -q_max), q_max)  # np.clip's result, without its Python wrapper


#: Floor of scale's max|q_i| (all wheels at rest): q_max / 1e-300 stays finite for every q_max
#: up to 1e8 m/s, while the smallest normal float, 2^-1022, overflowed from q_max = 4 m/s.
#: The result is the same: below the floor the factor is min(1, a huge ratio) = 1.
_PEAK_FLOOR = 1e-300


def scale(q: np.ndarray, q_max: float) -> np.ndarray:
    """VS (Algorithm 1): scale all wheels by q_max / max|q_i| when that exceeds q_max."""
    peak = np.max(np.abs(q), axis=-1, keepdims=True)
    return q * np.minimum(1.0, q_max / np.maximum(peak, _PEAK_FLOOR))


def priority(q: np.ndarray, q_max: float, robot: RobotParams, share: float) -> np.ndarray:
    """TP (Section 4.4) with minimum translational share ``share``: see the module docstring."""
    return _priority(q, q_max, wheels_to_body_matrix(robot)[2], robot.wheel_distance, share)


def _priority(q: np.ndarray, q_max: float, omega_row: np.ndarray, wheel_distance: float, share: float) -> np.ndarray:
    """TP with omega = ``omega_row`` . q (the last row of P(0), computed once by the caller)."""
    q = np.asarray(q, dtype=float)
    q_r = wheel_distance * (q @ omega_row)  # (...,), the same on every wheel
    q_t = q - q_r[..., None]
    a_t = np.max(np.abs(q_t), axis=-1)
    alpha0 = np.minimum(1.0, _ratio(share * q_max, a_t))
    base = alpha0[..., None] * q_t
    abs_qr = np.broadcast_to(np.abs(q_r)[..., None], base.shape)
    beta = np.clip(np.min(_ratio(q_max - np.sign(q_r)[..., None] * base, abs_qr), axis=-1), 0.0, 1.0)
    rot = (beta * q_r)[..., None]
    alpha_bounds = _ratio(q_max - np.sign(q_t) * rot, np.abs(q_t))
    alpha = np.clip(np.min(alpha_bounds, axis=-1), alpha0, 1.0)
    applied = alpha[..., None] * q_t + rot
    within = np.max(np.abs(q), axis=-1, keepdims=True) <= q_max
    return np.where(within, q, applied)


def _ratio(numerator: np.ndarray | float, denominator: np.ndarray) -> np.ndarray:
    """The quotient where the denominator is positive, +inf where it is 0 (no bound)."""
    num = np.broadcast_to(numerator, np.shape(denominator)).astype(float)
    with np.errstate(over="ignore"):  # a subnormal denominator: the bound is +inf, which is right
        return np.divide(num, denominator, out=np.full(np.shape(denominator), np.inf), where=denominator > 0.0)


def saturation_function(
    strategy: Saturation | str, robot: RobotParams, share: float = 0.5
) -> Callable[[np.ndarray], np.ndarray] | None:
    """The strategy as one function of the commanded speeds q (..., 3) at ``robot.q_max``, bound once.

    None for ``"none"`` (the commanded speeds are applied).  The envs bind it at construction,
    so nothing is parsed or checked per step.

    Raises:
        ValueError: an unknown strategy or a share outside [0, 1].
    """
    strategy = Saturation.parse(strategy)
    q_max = robot.q_max
    if strategy is Saturation.NONE:
        return None
    if strategy is Saturation.CLIP:
        return functools.partial(clip, q_max=q_max)
    if strategy is Saturation.SCALE:
        return functools.partial(scale, q_max=q_max)
    share = unit_interval("priority_share", share)
    row = wheels_to_body_matrix(robot)[2]
    return functools.partial(_priority, q_max=q_max, omega_row=row, wheel_distance=robot.wheel_distance, share=share)


def saturate(q: np.ndarray, strategy: Saturation | str, robot: RobotParams, share: float = 0.5) -> np.ndarray:
    """Applied wheel speeds for commanded ``q`` (..., 3) under ``strategy`` (see :func:`saturation_function`)."""
    function = saturation_function(strategy, robot, share)
    return q if function is None else function(q)
