"""One sampling period of the path-following closed loop: the single source of truth.

The env, the batched env and the MPC's prediction models all call :func:`evaluate_law` and
:func:`advance` (:func:`closed_loop_step` is the two together).  Per step (the conventions
are in docs/environment.md, "One step"):

1. look up the virtual vehicle's frame at s and form the errors (Eq. 7);
2. evaluate the law (Eq. 9) at the sampling instant and hold it over the step (zero-order
   hold): commanded wheel speeds q = u_R g(state) are constant within the step;
3. drive the wheels (:class:`Drive`): saturate q at the wheel limit (NumPy only; the MPC
   keeps q feasible so applied = commanded), follow the saturated command through the
   motors' lag and meet the ground with each wheel's traction;
4. move the robot with the body velocity P(0) q_effective (Eq. 6, with the robot's true
   wheel distance), integrated with ``"euler"`` (the paper's preset: explicit Euler of
   Eq. 1, which reproduces Table 1) or ``"exact"`` (the exact solution of Eq. 1 under the
   held body velocity);
5. advance the virtual vehicle with the *commanded* u_R: s += Delta k_s u_R.

The paper's robot is the identity case of step 3 (:func:`ideal_drive`: the full limit, no
lag, traction 1, the nominal geometry), which is what ``drive=None`` means; a perturbed
robot (:mod:`omr_gym.perturbation`) passes its own.  Since the wheel speeds are held, a
constraint on them at the sampling instants bounds them over the whole step, for both
integrators.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from omr_gym.backend import NUMPY, Namespace, Triple, Value, new_named
from omr_gym.choices import Choice
from omr_gym.control_law import LawOutput, control_law, tracking_errors
from omr_gym.paths import Path, PathFrame
from omr_gym.robot import RobotParams, body_from_wheels, body_to_world

if TYPE_CHECKING:  # the config imports this module (for Integrator)
    from omr_gym.config import EnvConfig

__all__ = [
    "Advance",
    "Drive",
    "Integrator",
    "LawEvaluation",
    "State",
    "StepOutput",
    "advance",
    "closed_loop_step",
    "drive_wheels",
    "evaluate_law",
    "ideal_drive",
    "integrate",
    "motor_response",
]

#: Maps commanded wheel speeds (..., 3) in m/s to applied ones at the nominal limit (NumPy).
SaturationFn = Callable[[np.ndarray], np.ndarray]


class Integrator(Choice):
    """How the pose moves under the held body velocity over one step."""

    EULER = "euler"  # paper preset
    EXACT = "exact"  # exact integration of the held body velocity


_EULER = Integrator.EULER  # a module name: an enum class attribute costs ~50 ns more per step


class State(NamedTuple):
    """The closed loop's state: the robot pose (x, y, theta) in m, m, rad and the virtual vehicle's arc length s in m.

    Floats (the single env), (N,) arrays (the batched env) or CasADi symbols (the MPC).
    """

    x: Value
    y: Value
    theta: Value
    s: Value


class Drive(NamedTuple):
    """The robot's wheels over one step (step 3 of the module docstring).

    Floats, or (N,) arrays in the batched env, or CasADi symbols in a plant-aware MPC.

    Attributes:
        motor: the wheel speeds at the start of the step in m/s (the motors' state; unused
            without a lag).
        lag: (a, b) = (exp(-Delta / tau), (1 - a) tau / Delta) of
            :func:`omr_gym.perturbation.lag_factors`, or None when the wheels follow the
            saturated command at once.
        limit_ratio: the true wheel limit / the nominal q_max (1: the full limit).
        traction: the three wheels' traction factors (ground speed / wheel speed).
        wheel_distance: the true L_w in m.
    """

    motor: Triple
    lag: tuple[float, float] | None
    limit_ratio: Value
    traction: Triple
    wheel_distance: Value


#: Full traction on every wheel (the paper's robot): one shared object, which
#: :func:`drive_wheels` recognises to skip multiplying by 1.0 (x * 1.0 is x, bit for bit).
FULL_TRACTION: Triple = (1.0, 1.0, 1.0)


def ideal_drive(robot: RobotParams) -> Drive:
    """The paper's robot: the full wheel limit, no motor lag, traction 1 and the nominal L_w."""
    return Drive((0.0, 0.0, 0.0), None, 1.0, FULL_TRACTION, robot.wheel_distance)


class Advance(NamedTuple):
    """One step of the robot and the virtual vehicle (:func:`advance`), in m/s unless stated.

    Attributes:
        x, y, theta, s: the next pose (m, m, rad) and arc length (m).
        commanded: wheel speeds (q1, q2, q3) the law commands, u_R times the law's per-unit ones.
        applied: after the saturation strategy at the drive's limit (what the driver outputs).
        motor: the wheel speeds at the end of the step (the next motor state; ``applied``
            without a lag).
        effective: the ground speeds: the mean wheel speed over the step times the traction.
        body: the body velocity (u, v, omega) in m/s, m/s, rad/s the robot moved with
            (Eq. 6 of the effective speeds, with the drive's wheel distance).
    """

    x: Value
    y: Value
    theta: Value
    s: Value
    commanded: Triple
    applied: Triple
    motor: Triple
    effective: Triple
    body: Triple


class StepOutput(NamedTuple):
    """Result of :func:`closed_loop_step`: the law at the sampling instant and the step it commands."""

    evaluation: LawEvaluation
    moved: Advance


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


def evaluate_law(state: State, path: Path, config: EnvConfig, xp: Namespace = NUMPY) -> LawEvaluation:
    """Steps 1-2: frame at s, errors (Eq. 7) and the law per unit u_R (Eq. 9).

    Args:
        state: the pose (x, y, theta) in m, m, rad and the arc length s in m at which the
            law is evaluated (the measured pose on a perturbed robot).
        path: the reference path.
        config: the loop's configuration (``robot`` and ``gains`` are read).
        xp: the backend namespace (floats, arrays or CasADi symbols).

    Returns:
        The frame at s, the errors (x_e, y_e, theta_e) and the law per unit u_R.
    """
    x, y, theta, s = state
    frame = path.frame(s, xp)
    x_e, y_e, theta_e = tracking_errors(x, y, theta, frame, xp)
    law = control_law(x_e, y_e, theta_e, theta, frame, config.gains, config.robot, xp)
    return new_named(LawEvaluation, (frame, x_e, y_e, theta_e, law))


def advance(
    state: State,
    u_R: Value,
    law: LawOutput,
    config: EnvConfig,
    saturation: SaturationFn | None = None,
    drive: Drive | None = None,
    xp: Namespace = NUMPY,
) -> Advance:
    """Steps 3-5: drive the wheels, move the robot (Eq. 6 and Eq. 1), advance the virtual vehicle.

    Args:
        state: the true pose and arc length at the sampling instant.
        u_R: the forward velocity in m/s acting over the step (>= 0).
        law: the law per unit u_R at the sampling instant (:func:`evaluate_law`).
        config: the loop's configuration (``robot``, ``dt``, ``integrator`` are read).
        saturation: the strategy at the nominal limit (NumPy, from
            :func:`omr_gym.saturation.saturation_function`); None applies the commanded
            speeds.  At a drive's lower limit r q_max it is applied as r sat(q / r) (every
            strategy is homogeneous); speeds within the limit are never passed to it (every
            strategy leaves them unchanged, bit for bit).
        drive: the robot's wheels (:class:`Drive`); None for the paper's robot (:func:`ideal_drive`).
        xp: the backend namespace.

    Returns:
        The next pose and arc length and the wheel speeds of the step (:class:`Advance`).
    """
    commanded, applied, motor, effective, body = drive_wheels(law, u_R, config.robot, saturation, drive, xp)
    x, y, theta, s = state
    nx, ny, ntheta = integrate(x, y, theta, body, config.dt, config.integrator, xp)
    return new_named(
        Advance, (nx, ny, ntheta, s + config.dt * law.k_s * u_R, commanded, applied, motor, effective, body)
    )


def drive_wheels(
    law: LawOutput,
    u_R: Value,
    robot: RobotParams,
    saturation: SaturationFn | None = None,
    drive: Drive | None = None,
    xp: Namespace = NUMPY,
) -> tuple[Triple, Triple, Triple, Triple, Triple]:
    """Step 3 and Eq. 6: the wheel speeds of commanding u_R g and the body velocity they give.

    Args:
        law: the law per unit u_R at the sampling instant.
        u_R: the forward velocity in m/s (>= 0).
        robot: the nominal robot (the strategy's q_max, the wheel angle, L_w).
        saturation: as :func:`advance`.
        drive: the robot's wheels; None for the paper's robot.  With None this is also what a
            controller that knows only the nominal model believes its wheels did (the perturbed
            envs' ``info["wheel_speeds_applied"]`` and ``info["body_velocity"]``).
        xp: the backend namespace.

    Returns:
        (commanded, applied, motor, effective, body) as in :class:`Advance`.
    """
    if drive is None:
        drive = ideal_drive(robot)
    commanded = (law.q1 * u_R, law.q2 * u_R, law.q3 * u_R)
    ratio = drive.limit_ratio
    # every strategy leaves speeds within the limit as they are
    if saturation is None or (xp.name == "math" and _within(law, u_R, ratio, robot.q_max)):
        applied = commanded
    else:
        applied = _at_limit(commanded, law, u_R, ratio, robot.q_max, saturation, xp)
    if drive.lag is None:
        motor = mean = applied
    else:
        motor, mean = motor_response(drive.motor, applied, *drive.lag)
    traction = drive.traction
    if traction is FULL_TRACTION:  # the identity: the ground speeds are the wheel speeds
        effective = mean
    else:
        t1, t2, t3 = traction
        effective = (t1 * mean[0], t2 * mean[1], t3 * mean[2])
    return commanded, applied, motor, effective, body_from_wheels(*effective, robot, drive.wheel_distance)


def _within(law: LawOutput, u_R: Value, ratio: Value, q_max: float) -> Value:
    """Whether the peak wheel speed commanded with u_R is within the drive's limit ``ratio`` q_max."""
    return law.peak * u_R <= ratio * q_max


def _at_limit(
    q: Triple, law: LawOutput, u_R: Value, ratio: Value, q_max: float, saturation: SaturationFn, xp: Namespace
) -> Triple:
    """The strategy at the limit ``ratio`` q_max: r sat(q / r); rows within the limit (:func:`_within`) pass q.

    ``q`` are the wheel speeds the law ``law`` commands with u_R.  On arrays the applied speeds
    are the :class:`~omr_gym.backend.Columns` of the strategy's output (the info stacks them
    again with one copy).
    """
    if xp.name == "math":  # (a float within the limit never gets here)
        stacked = xp.stack(q)  # MATH's: a new float64 array (a call a trace records: omr_gym.kernel)
        out = saturation(stacked) if ratio == 1.0 else saturation(stacked / ratio) * ratio
        return out[0], out[1], out[2]
    stacked = xp.stack(q)
    if isinstance(ratio, float) and ratio == 1.0:  # the full limit (the paper's robot)
        out = saturation(stacked)  # rows within the limit come back as they are (every strategy's rule)
    else:  # r sat(q / r) is not q bit for bit where q is within the limit: keep those rows
        r = np.asarray(ratio, dtype=float)[..., None]
        within = np.asarray(_within(law, u_R, ratio, q_max))  # only here: the full limit needs no test
        out = np.where(within[..., None], stacked, saturation(stacked / r) * r)
    return xp.columns(out)


def motor_response(start: Triple, target: Triple, a: Value, b: Value) -> tuple[Triple, Triple]:
    """Exact zero-order hold of tau q_dot = q* - q over one step: the end speeds and the means.

    q(Delta) = q* + (q0 - q*) a and the mean over the step is q* + (q0 - q*) b, with
    a = exp(-Delta / tau) and b = (1 - a) tau / Delta (:func:`omr_gym.perturbation.lag_factors`).
    """
    (s1, s2, s3), (q1, q2, q3) = start, target
    end = (q1 + (s1 - q1) * a, q2 + (s2 - q2) * a, q3 + (s3 - q3) * a)
    mean = (q1 + (s1 - q1) * b, q2 + (s2 - q2) * b, q3 + (s3 - q3) * b)
    return end, mean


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
    state: State,
    u_R: Value,
    path: Path,
    config: EnvConfig,
    saturation: SaturationFn | None = None,
    drive: Drive | None = None,
    xp: Namespace = NUMPY,
) -> StepOutput:
    """One sampling period from ``state``: the law there (:func:`evaluate_law`) and the step (:func:`advance`).

    Works element-wise on arrays of any shape and, with ``xp=casadi_ops()`` and no
    saturation, on CasADi symbols.
    """
    ev = evaluate_law(state, path, config, xp)
    return StepOutput(ev, advance(state, u_R, ev.law, config, saturation, drive, xp))
