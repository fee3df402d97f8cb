"""One sampling period of the path-following closed loop: the single source of truth.

The env, the batched env and the MPC's prediction model all call :func:`closed_loop_step`.
Per step (DESIGN.md, "Sampling and prediction"):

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

from omr_gym.backend import NUMPY
from omr_gym.choices import Choice
from omr_gym.control_law import ControlGains, LawOutput, control_law, tracking_errors
from omr_gym.paths import Path
from omr_gym.robot import RobotParams, body_from_wheels, body_to_world

__all__ = ["Integrator", "LawEvaluation", "StepOutput", "advance", "closed_loop_step", "evaluate_law"]


class Integrator(Choice):
    EULER = "euler"  # paper preset
    EXACT = "exact"  # exact integration of the held body velocity


class StepOutput(NamedTuple):
    """Result of one step; errors and wheel speeds are those at the start of the step."""

    x: object  # next pose and arc length
    y: object
    theta: object
    s: object
    x_e: object  # errors at the sampling instant (Eq. 7)
    y_e: object
    theta_e: object
    law: LawOutput  # per unit u_R
    wheels_commanded: tuple  # (q1, q2, q3) in m/s
    wheels_applied: tuple
    body_applied: tuple  # (u, v, omega) the robot actually moved with


def _sinc(h, xp):
    small = xp.abs(h) < 1e-4
    safe = xp.where(small, 1.0, h)
    return xp.where(small, 1.0 - h * h / 6.0, xp.sin(safe) / safe)


class LawEvaluation(NamedTuple):
    """The law evaluated at one sampling instant (errors in m and rad, law per unit u_R)."""

    frame: object
    x_e: object
    y_e: object
    theta_e: object
    law: LawOutput


def evaluate_law(x, y, theta, s, path: Path, robot: RobotParams, gains: ControlGains,
                 xp=NUMPY) -> LawEvaluation:
    """Steps 1-2: frame at s, errors (Eq. 7) and the law per unit u_R (Eq. 9)."""
    frame = path.frame(s, xp)
    x_e, y_e, theta_e = tracking_errors(x, y, theta, frame, xp)
    return LawEvaluation(frame, x_e, y_e, theta_e,
                         control_law(x_e, y_e, theta_e, theta, frame, gains, robot, xp))


def advance(
    x, y, theta, s, u_R,
    law: LawOutput,
    robot: RobotParams,
    dt: float,
    integrator: Integrator = Integrator.EULER,
    saturation: Callable[[np.ndarray], np.ndarray] | None = None,
    xp=NUMPY,
):
    """Steps 3-5: saturate, move the robot, advance the virtual vehicle.

    Returns (x, y, theta, s, commanded, applied, body_applied) with wheel speeds as
    (q1, q2, q3) tuples in m/s and the applied body velocity (u, v, omega).
    """
    commanded = (law.q1 * u_R, law.q2 * u_R, law.q3 * u_R)
    if saturation is None:
        applied = commanded
    else:
        q = saturation(np.stack(np.broadcast_arrays(*commanded), axis=-1))
        applied = (q[..., 0], q[..., 1], q[..., 2])
    u, v, omega = body_from_wheels(*applied, robot)
    if integrator == Integrator.EULER:
        heading, factor = theta, dt
    else:
        heading, factor = theta + 0.5 * dt * omega, dt * _sinc(0.5 * dt * omega, xp)
    vx, vy = body_to_world(u, v, heading, xp)  # Eq. 1
    return (
        x + factor * vx,
        y + factor * vy,
        theta + dt * omega,
        s + dt * law.k_s * u_R,
        commanded,
        applied,
        (u, v, omega),
    )


def closed_loop_step(
    x, y, theta, s, u_R,
    path: Path,
    robot: RobotParams,
    gains: ControlGains,
    dt: float,
    integrator: Integrator = Integrator.EULER,
    saturation: Callable[[np.ndarray], np.ndarray] | None = None,
    xp=NUMPY,
) -> StepOutput:
    """Advance pose (x, y, theta) and arc length s by one sampling period ``dt`` s.

    ``saturation`` maps commanded wheel speeds (..., 3) to applied ones (NumPy only);
    ``None`` applies the commanded speeds.  Works element-wise on arrays of any shape and,
    with ``xp=casadi_ops()`` and no saturation, on CasADi symbols.
    """
    ev = evaluate_law(x, y, theta, s, path, robot, gains, xp)
    nx, ny, nth, ns, commanded, applied, body = advance(
        x, y, theta, s, u_R, ev.law, robot, dt, integrator, saturation, xp)
    return StepOutput(nx, ny, nth, ns, ev.x_e, ev.y_e, ev.theta_e, ev.law, commanded, applied, body)
