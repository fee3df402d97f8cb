"""Three-wheeled omnidirectional robot: wheel kinematics (paper Section 2, Eq. 1-6)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from omr_gym.backend import NUMPY, Namespace, Value
from omr_gym.validation import in_range

__all__ = [
    "RobotParams",
    "body_from_wheels",
    "body_to_world",
    "wheel_jacobian",
    "wheel_speeds",
    "wheels_to_body_matrix",
]


@dataclass(frozen=True)
class RobotParams:
    """Geometry and actuator limit of the robot.

    Attributes:
        wheel_distance: L_w, distance from the centre R to each wheel, in m (paper: 0.2),
            in [1e-3, 10] m.
        wheel_angle: delta, angle of the wheel orientation in the body frame, in rad
            (paper: pi/6, wheels 120 deg apart), in (0, 17 pi/36] (85 deg: at pi/2 wheels 1
            and 2 are parallel and Eq. 4's J is singular).
        q_max: largest admissible wheel speed |q_i|, in m/s (paper: 0.3), in [1e-4, 100] m/s.

    The ranges are :data:`omr_gym.validation.RANGES`' (docs/environment.md, "Ranges").
    """

    wheel_distance: float = 0.2
    wheel_angle: float = math.pi / 6
    q_max: float = 0.3

    def __post_init__(self) -> None:
        for name in ("wheel_distance", "wheel_angle", "q_max"):
            object.__setattr__(self, name, in_range(f"RobotParams.{name}", getattr(self, name), f"robot.{name}"))

    @functools.cached_property
    def _wheel_terms(self) -> tuple[float, float, float]:
        """(cos delta, sin delta, L_w): the constants of Eq. 4 and Eq. 6, computed once per robot."""
        return math.cos(self.wheel_angle), math.sin(self.wheel_angle), self.wheel_distance

    @property
    def max_rotational_speed(self) -> float:
        """Largest |omega| in rad/s with no translation: q_max / L_w (paper: 1.5 rad/s)."""
        return self.q_max / self.wheel_distance

    @property
    def max_translational_speed(self) -> float:
        """Circumradius in m/s of the hexagon of feasible (u, v) at omega = 0.

        The wheel rows of Eq. 4 are unit vectors at delta, pi - delta and -pi/2, so the
        feasible set max_i |n_i . (u, v)| <= q_max is a hexagon with inradius q_max
        (reached in the directions of the wheels) and circumradius q_max / cos(pi/6)
        for delta = pi/6: 0.3464 m/s, not the 0.4 m/s the paper states.
        """
        # Adjacent wheel normals (+-n_i) are pi/2 - delta or 2 delta apart; a vertex of the
        # polygon where two neighbours are active lies at q_max / cos(gap / 2).
        gap = max(math.pi / 2 - self.wheel_angle, 2.0 * self.wheel_angle)
        return self.q_max / math.cos(gap / 2.0)


def wheel_jacobian(params: RobotParams) -> np.ndarray:
    """The 3x3 matrix J of Eq. 4 mapping body velocities (u, v, omega) to wheel speeds."""
    c, s, L = math.cos(params.wheel_angle), math.sin(params.wheel_angle), params.wheel_distance
    return np.array([[c, s, L], [-c, s, L], [0.0, -1.0, L]])


def wheels_to_body_matrix(params: RobotParams) -> np.ndarray:
    """P(0) of Eq. 6, the inverse of :func:`wheel_jacobian`, in closed form."""
    c, s, L = math.cos(params.wheel_angle), math.sin(params.wheel_angle), params.wheel_distance
    k = 1.0 / (2.0 * (1.0 + s))
    return np.array(
        [
            [1.0 / (2.0 * c), -1.0 / (2.0 * c), 0.0],
            [k, k, -2.0 * k],
            [k / L, k / L, (1.0 - 2.0 * k) / L],
        ]
    )


def wheel_speeds(u: Value, v: Value, omega: Value, params: RobotParams) -> tuple[Value, Value, Value]:
    """Eq. 4, component-wise: wheel speeds (q1, q2, q3) in m/s from body velocities.

    Works on floats, NumPy arrays (any shape) and CasADi symbols alike.
    """
    c, s, L = params._wheel_terms
    sv, rot = s * v, L * omega  # shared by the wheels: computed once (the same floats as written out per wheel)
    return (c * u + sv + rot, -c * u + sv + rot, rot - v)  # rot - v is -v + rot exactly (IEEE: x - y = x + -y)


def body_from_wheels(
    q1: Value, q2: Value, q3: Value, params: RobotParams, wheel_distance: Value = None
) -> tuple[Value, Value, Value]:
    """Eq. 6 without the rotation, component-wise: body velocities (u, v, omega) = P(0) q.

    ``wheel_distance``: the L_w in m of the robot that moves (a real robot's may differ from
    the nominal one); None takes ``params.wheel_distance``.  u and v do not depend on it.
    """
    c, s, L = params._wheel_terms
    u = (q1 - q2) / (2.0 * c)
    v = (q1 + q2 - 2.0 * q3) / (2.0 * (1.0 + s))
    omega = (q3 + v) / (L if wheel_distance is None else wheel_distance)
    return u, v, omega


def body_to_world(u: Value, v: Value, theta: Value, xp: Namespace = NUMPY) -> tuple[Value, Value]:
    """Eq. 1: world-frame translational velocity (x_dot, y_dot) of body velocity (u, v)."""
    c, s = xp.cos(theta), xp.sin(theta)
    return c * u - s * v, s * u + c * v
