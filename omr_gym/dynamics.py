"""One sampling period of the path-following closed loop: the single source of truth.

The env, the batched env and the MPC's prediction model all call :func:`evaluate_law` and
:func:`advance` (:func:`closed_loop_step` is the two together).  Per step (the conventions
are in docs/environment.md, "One step"):

1. look up the virtual vehicle's frame at s and form the errors (Eq. 7);
2. evaluate the law (Eq. 9) at the sampling instant and hold it over the step (zero-order
   hold): commanded wheel speeds q = u_R g(state) are constant within the step;
3. saturate q (NumPy only; the MPC keeps q feasible so applied = commanded);
4. move the robot with the applied body velocity P(0) q_applied (Eq. 6), integrated with
   ``"euler"`` (the paper's preset: explicit Euler of Eq. 1, which reproduces Table 1) or
   ``"exact"`` (the exact solution of Eq. 1 under the held body velocity);
5. advance the virtual vehicle with the *commanded* u_R: s += Delta k_s u_R.

Since the wheel speeds are held, a constraint on them at the sampling instants bounds them
over the whole step, for both integrators.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from omr_gym.backend import NUMPY, Namespace, Value, new_named
from omr_gym.choices import Choice
from omr_gym.control_law import ControlGains, LawOutput, control_law, tracking_errors
from omr_gym.paths import Path, PathFrame
from omr_gym.robot import RobotParams, body_from_wheels, body_to_world

__all__ = [
    "Advance",
    "Integrator",
    "LawEvaluation",
    "StepOutput",
    "advance",
    "closed_loop_step",
    "evaluate_law",
    "integrate",
]

#: Three backend-generic values: wheel speeds (q1, q2, q3) or a body velocity (u, v, omega).
Triple = tuple[Value, Value, Value]


class Integrator(Choice):
    """How the pose moves under the held body velocity over one step."""

    EULER = "euler"  # paper preset
    EXACT = "exact"  # exact integration of the held body velocity


_EULER = Integrator.EULER  # a module name: an enum class attribute costs ~50 ns more per step


class Advance(NamedTuple):
    """One step of the robot and the virtual vehicle (:func:`advance`).

    Attributes:
        x, y, theta, s: the next pose (m, m, rad) and arc length (m).
        commanded: wheel speeds (q1, q2, q3) the law commands, m/s.
        applied: wheel speeds after saturation, m/s.
        body: the applied body velocity (u, v, omega) in m/s, m/s, rad/s.
    """

    x: Value
    y: Value
    theta: Value
    s: Value
    commanded: Triple
    applied: Triple
    body: Triple


class StepOutput(NamedTuple):
    """Result of one step; errors and wheel speeds are those at the start of the step."""

    x: Value  # next pose and arc length
    y: Value
    theta: Value
    s: Value
    x_e: Value  # errors at the sampling instant (Eq. 7)
    y_e: Value
    theta_e: Value
    law: LawOutput  # per unit u_R
    wheels_commanded: Triple  # (q1, q2, q3) in m/s
    wheels_applied: Triple
    body_applied: Triple  # (u, v, omega) the robot actually moved with


def _sinc(h: Value, xp: Namespace) -> Value:
    small = xp.abs(h) < 1e-4
    safe = xp.where(small, 1.0, h)
    return xp.where(small, 1.0 - h * h / 6.0, xp.sin(safe) / safe)


class LawEvaluation(NamedTuple):
    """The law evaluated at one sampling instant (errors in m and rad, law per unit u_R)."""

    frame: PathFrame
    x_e: Value
    y_e: Value
    theta_e: Value
    law: LawOutput


def evaluate_law(
    x: Value,
    y: Value,
    theta: Value,
    s: Value,
    path: Path,
    robot: RobotParams,
    gains: ControlGains,
    xp: Namespace = NUMPY,
) -> LawEvaluation:
    """Steps 1-2: frame at s, errors (Eq. 7) and the law per unit u_R (Eq. 9).

    Args:
        x: robot x position in m.
        y: robot y position in m.
        theta: robot heading in rad.
        s: the virtual vehicle's arc length in m.
        path: the reference path.
        robot: geometry and wheel limit.
        gains: the law's gains.
        xp: the backend namespace (floats, arrays or CasADi symbols).

    Returns:
        The frame at s, the errors (x_e, y_e, theta_e) and the law per unit u_R.
    """
    frame = path.frame(s, xp)
    x_e, y_e, theta_e = tracking_errors(x, y, theta, frame, xp)
    law = control_law(x_e, y_e, theta_e, theta, frame, gains, robot, xp)
    return new_named(LawEvaluation, (frame, x_e, y_e, theta_e, law))


def advance(
    x: Value,
    y: Value,
    theta: Value,
    s: Value,
    u_R: Value,
    law: LawOutput,
    robot: RobotParams,
    dt: float,
    integrator: Integrator = Integrator.EULER,
    saturation: Callable[[np.ndarray], np.ndarray] | None = None,
    xp: Namespace = NUMPY,
) -> Advance:
    """Steps 3-5: saturate, move the robot (Eq. 6 and Eq. 1), advance the virtual vehicle.

    Args:
        x: robot x position in m at the sampling instant.
        y: robot y position in m.
        theta: robot heading in rad.
        s: the virtual vehicle's arc length in m.
        u_R: the forward velocity in m/s, held over the step.
        law: the law per unit u_R at the sampling instant (:func:`evaluate_law`).
        robot: geometry and wheel limit.
        dt: the sampling period in s.
        integrator: Euler (the paper's) or exact integration of the held velocity.
        saturation: maps commanded wheel speeds (..., 3) to applied ones (NumPy only);
            None applies the commanded speeds.
        xp: the backend namespace.

    Returns:
        The next pose and arc length, the commanded and applied wheel speeds and the
        applied body velocity.
    """
    commanded = (law.q1 * u_R, law.q2 * u_R, law.q3 * u_R)
    if saturation is None:
        applied = commanded
    else:
        q = saturation(np.stack(np.broadcast_arrays(*commanded), axis=-1))
        applied = (q[..., 0], q[..., 1], q[..., 2])
    body = body_from_wheels(*applied, robot)
    nx, ny, ntheta = integrate(x, y, theta, body, dt, integrator, xp)
    return new_named(Advance, (nx, ny, ntheta, s + dt * law.k_s * u_R, commanded, applied, body))


def integrate(
    x: Value, y: Value, theta: Value, body: Triple, dt: float, integrator: Integrator, xp: Namespace = NUMPY
) -> tuple[Value, Value, Value]:
    """Step 4's motion: the pose after ``dt`` s under the held body velocity (Eq. 1).

    Args:
        x: x position in m at the sampling instant.
        y: y position in m.
        theta: heading in rad.
        body: the body velocity (u, v, omega) held over the step, m/s, m/s, rad/s.
        dt: the sampling period in s.
        integrator: explicit Euler (the paper's) or the exact solution for the held velocity.
        xp: the backend namespace.
    """
    u, v, omega = body
    if integrator == _EULER:
        heading, factor = theta, dt
    else:
        heading, factor = theta + 0.5 * dt * omega, dt * _sinc(0.5 * dt * omega, xp)
    vx, vy = body_to_world(u, v, heading, xp)  # Eq. 1
    return x + factor * vx, y + factor * vy, theta + dt * omega


def closed_loop_step(
    x: Value,
    y: Value,
    theta: Value,
    s: Value,
    u_R: Value,
    path: Path,
    robot: RobotParams,
    gains: ControlGains,
    dt: float,
    integrator: Integrator = Integrator.EULER,
    saturation: Callable[[np.ndarray], np.ndarray] | None = None,
    xp: Namespace = NUMPY,
) -> StepOutput:
    """Advance pose (x, y, theta) and arc length s by one sampling period ``dt`` s.

    ``saturation`` maps commanded wheel speeds (..., 3) to applied ones (NumPy only);
    ``None`` applies the commanded speeds.  Works element-wise on arrays of any shape and,
    with ``xp=casadi_ops()`` and no saturation, on CasADi symbols.
    """
    ev = evaluate_law(x, y, theta, s, path, robot, gains, xp)
    nx, ny, nth, ns, commanded, applied, body = advance(
        x, y, theta, s, u_R, ev.law, robot, dt, integrator, saturation, xp
    )
    return StepOutput(nx, ny, nth, ns, ev.x_e, ev.y_e, ev.theta_e, ev.law, commanded, applied, body)
