"""The path-following control law (paper Section 3, Eq. 7 and Eq. 9).

Given the robot pose, the virtual vehicle's frame on the path and the forward velocity
u_R, the law fixes the virtual vehicle's speed s_dot, the robot's moving direction phi and
its rotational speed omega.  Everything it commands is u_R times a function of the state,
which gives a closed-form largest feasible u_R for the wheel limit.

All functions work on floats, NumPy arrays (any shape, element-wise) and CasADi symbols.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from omr_gym.backend import NUMPY, Namespace, Value, new_named, wrap_angle
from omr_gym.paths import PathFrame
from omr_gym.robot import RobotParams, wheel_speeds
from omr_gym.validation import in_range

__all__ = [
    "ControlGains",
    "LawOutput",
    "control_law",
    "max_feasible_speed",
    "pose_from_errors",
    "tracking_errors",
]


@dataclass(frozen=True)
class ControlGains:
    """Gains of Eq. 9 (paper values k1 = 1.1, k2 = 0.8, k3 = 10).

    Attributes:
        k1: along-track gain, 1/m, in (0, 100]. The paper's 1.1 is outside its own stated
            range 0 < k1 <= 1; it is accepted (a warning-free choice, documented in docs/).
        k2: approach gain, dimensionless, in (0, 1) so that arcsin is defined.
        k3: orientation gain, 1/m (omega = -k3 theta_e u_R), in (0, 1e3].
        eps: epsilon of sigma(y_e), in m, in [1e-6, 1e6]; the paper does not state it.

    The ranges are :data:`omr_gym.validation.RANGES`' (docs/environment.md, "Ranges").
    """

    k1: float = 1.1
    k2: float = 0.8
    k3: float = 10.0
    eps: float = 0.01

    def __post_init__(self) -> None:
        for name in ("k1", "k2", "k3", "eps"):
            object.__setattr__(self, name, in_range(f"ControlGains.{name}", getattr(self, name), f"gains.{name}"))


def tracking_errors(
    x: Value, y: Value, theta: Value, frame: PathFrame, xp: Namespace = NUMPY
) -> tuple[Value, Value, Value]:
    """Eq. 7: the error (x_e, y_e, theta_e) of pose (x, y, theta) in the path frame.

    x_e, y_e in m (along and across the tangent), theta_e in rad wrapped into (-pi, pi].
    """
    dx, dy = x - frame.x, y - frame.y
    c, s = xp.cos(frame.phi), xp.sin(frame.phi)
    # c dy - s dx is -s dx + c dy exactly (IEEE: x - y = x + -y; + commutes), one negation fewer
    return c * dx + s * dy, c * dy - s * dx, wrap_angle(theta - frame.theta_d, xp)


def pose_from_errors(
    frame: PathFrame, x_e: Value, y_e: Value, theta_e: Value, xp: Namespace = NUMPY
) -> tuple[Value, Value, Value]:
    """The inverse of Eq. 7: the pose (x, y, theta) in m, m, rad whose error in ``frame`` is (x_e, y_e, theta_e).

    theta is theta_d + theta_e, unwrapped (``tracking_errors`` wraps it back).
    """
    c, s = xp.cos(frame.phi), xp.sin(frame.phi)
    return frame.x + c * x_e - s * y_e, frame.y + s * x_e + c * y_e, frame.theta_d + theta_e


class LawOutput(NamedTuple):
    """What Eq. 9 commands per unit forward velocity (multiply by u_R).

    k_s: virtual vehicle speed factor (s_dot = k_s u_R); u, v: body-frame velocity per unit
    u_R (Eq. 3); omega: rotational speed per unit u_R (rad/m); q1..q3: wheel speeds per
    unit u_R (Eq. 4); peak: max_i |q_i|, the largest of them (dimensionless): the peak
    commanded wheel speed of a step is ``peak * u_R`` (for u_R >= 0, max_i |q_i u_R| and
    (max_i |q_i|) u_R are the same float: rounding is monotone), and the largest feasible u_R
    is q_max / peak (:func:`max_feasible_speed`).
    """

    k_s: Value
    u: Value
    v: Value
    omega: Value
    q1: Value
    q2: Value
    q3: Value
    peak: Value


def control_law(
    x_e: Value,
    y_e: Value,
    theta_e: Value,
    theta: Value,
    frame: PathFrame,
    gains: ControlGains,
    robot: RobotParams,
    xp: Namespace = NUMPY,
) -> LawOutput:
    """Eq. 9 per unit u_R: the commanded virtual-vehicle speed, body velocity and wheel speeds."""
    sigma = xp.arcsin(gains.k2 * y_e / (xp.abs(y_e) + gains.eps))
    k_s = gains.k1 * x_e + xp.cos(sigma)
    omega = -gains.k3 * theta_e + frame.dtheta_d * k_s
    heading = frame.phi - sigma - theta  # phi - theta, with phi = phi_d - sigma (Eq. 9)
    u, v = xp.cos(heading), xp.sin(heading)
    q1, q2, q3 = wheel_speeds(u, v, omega, robot)
    peak = xp.max3(xp.abs(q1), xp.abs(q2), xp.abs(q3))
    return new_named(LawOutput, (k_s, u, v, omega, q1, q2, q3, peak))


def max_feasible_speed(law: LawOutput, q_max: Value, xp: Namespace = NUMPY) -> Value:
    """Largest u_R >= 0 with every commanded |q_i| = u_R |g_i| <= q_max, in m/s.

    Infinite where the law commands no wheel motion at all (impossible: the translational
    part alone has unit norm, so max_i |g_i| >= the hexagon's inradius ratio > 0).  ``xp`` is
    accepted for symmetry with the other functions; the quotient needs no namespace.
    """
    return q_max / law.peak
