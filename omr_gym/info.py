"""The ``info`` schema of both envs, declared once: every key with its unit and meaning.

The single env returns these keys as Python scalars and arrays of the stated shape; the
batched env stacks them with a leading axis of N sub-envs (see
:mod:`omr_gym.vector_env`).  ``when`` says which calls return a key: ``"state"`` keys come
with every observation (from ``reset`` and ``step``), ``"reset"`` keys with ``reset`` only,
``"step"`` keys with ``step`` only.  The builders are here, beside the schema: the batched
env's on arrays (:func:`state_info`, :func:`step_info`, :func:`truth_info`) and the single
env's on floats (:func:`float_info`, :func:`float_truth`: each dict in one display, every
array a view of one new array); tests/test_info.py checks both envs' keys and shapes against
:data:`INFO_KEYS`, so they cannot drift apart.

Under a perturbation (docs/robustness.md) every key but ``"truth"`` holds what a
controller on the robot can know: the measured pose and errors, what it commanded, and
its model of the rest (the strategy and P(0) at the nominal q_max and L_w).  The true
state and plant sit under the one key :data:`TRUTH_KEY`, for metrics; agents must not
read it (tests/test_perturbation.py checks agents/).  ``info["truth"]`` is a dict of the
fields :data:`TRUTH_FIELDS` in both envs: values of the stated shapes in the single env,
(N, ...) arrays in the batched env beside Gymnasium's ``"_" + field`` masks (what
``SyncVectorEnv`` makes of the single env's dict), so ``info["truth"]["pose"]`` works in both.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from omr_gym.backend import MATH, NUMPY, Namespace, Value
from omr_gym.cost import StageCost
from omr_gym.dynamics import Advance, LawEvaluation

__all__ = [
    "INFO_KEYS",
    "RESET_KEYS",
    "STATE_KEYS",
    "STEP_KEYS",
    "TRUTH_FIELDS",
    "TRUTH_KEY",
    "TRUTH_NAMES",
    "EpisodeEnd",
    "InfoKey",
    "float_info",
    "float_truth",
    "nominal_step_info",
    "state_info",
    "step_info",
    "truth_info",
]


class InfoKey(NamedTuple):
    """One ``info`` entry: its name, unit, shape in one env, when it is given, and meaning."""

    name: str
    unit: str
    shape: tuple[int, ...]
    when: str
    meaning: str


class EpisodeEnd(NamedTuple):
    """Why an episode ends after a step (both False: it goes on)."""

    off_path: Value
    path_end: Value


#: The one info key with the true state and plant (metrics only; agents must not read it).
TRUTH_KEY = "truth"

#: The fields of ``info["truth"]``: (name, shape in one env, unit, meaning).  The per-step
#: fields describe the step that led to the state (zero, and False, at reset).
TRUTH_FIELDS: tuple[tuple[str, tuple[int, ...], str, str], ...] = (
    ("pose", (3,), "m, m, rad", "the true pose (x, y, theta)"),
    ("tracking_errors", (3,), "m, m, rad", "the true path-frame error (x_e, y_e, theta_e), Eq. 7"),
    ("q_max", (), "m/s", "the true wheel limit (battery)"),
    ("wheel_distance", (), "m", "the true L_w (geometry)"),
    ("traction", (3,), "", "the wheels' traction factors"),
    ("wheel_speeds_applied", (3,), "m/s", "the strategy's output at the true limit (the driver's)"),
    ("wheel_speeds_motor", (3,), "m/s", "the wheel speeds at the end of the step (motor lag)"),
    ("wheel_speeds_effective", (3,), "m/s", "the ground speeds: mean wheel speed over the step x traction"),
    ("body_velocity", (3,), "m/s, m/s, rad/s", "the true body velocity over the step"),
    ("saturated", (), "", "a commanded |q_i| exceeded the TRUE limit (relative tolerance 1e-9)"),
)

#: The field names of ``info["truth"]``, in order.
TRUTH_NAMES: tuple[str, ...] = tuple(name for name, _, _, _ in TRUTH_FIELDS)
#: Their masks' names in the batched env (Gymnasium's ``"_" + field``).
_TRUTH_MASKS = tuple("_" + name for name in TRUTH_NAMES)

INFO_KEYS: tuple[InfoKey, ...] = (
    InfoKey("s", "m", (), "state", "arc length of the virtual vehicle (unwrapped on closed paths)"),
    InfoKey("pose", "m, m, rad", (3,), "state", "robot pose (x, y, theta) in the world frame, as measured"),
    InfoKey("tracking_errors", "m, m, rad", (3,), "state", "path-frame error (x_e, y_e, theta_e), Eq. 7"),
    InfoKey("max_feasible_speed", "m/s", (), "state", "largest u_R keeping every commanded wheel within q_max"),
    InfoKey(
        TRUTH_KEY,
        "",
        (),
        "state",
        "metrics only, never for agents: the true pose, errors and plant (docs/robustness.md; "
        "the same as the measured keys in the nominal preset)",
    ),
    InfoKey("path", "", (), "reset", "the episode's Path object (new at every reset on 'random' or a path choice)"),
    InfoKey("wheel_speeds_commanded", "m/s", (3,), "step", "wheel speeds (q1, q2, q3) the law commanded, Eq. 4"),
    InfoKey("wheel_speeds_applied", "m/s", (3,), "step", "wheel speeds after the saturation strategy"),
    InfoKey("body_velocity", "m/s, m/s, rad/s", (3,), "step", "applied body velocity (u, v, omega), Eq. 6"),
    InfoKey("saturated", "", (), "step", "a commanded |q_i| exceeded q_max (relative tolerance 1e-9)"),
    InfoKey("speed", "m/s", (), "step", "applied translational speed |(u, v)| over the step"),
    InfoKey("virtual_vehicle_speed", "m/s", (), "step", "s_dot = k_s u_R of the virtual vehicle (Eq. 9)"),
    InfoKey("action", "m/s", (), "step", "the u_R chosen, clipped to the action space (it acts d steps later)"),
    InfoKey("cost_tracking", "", (), "step", "x^T Q x at the sampling instant"),
    InfoKey("cost_speed", "", (), "step", "R (u_R - u_ref)^2"),
    InfoKey("cost_wheel", "", (), "step", "wheel_penalty * sum_i max(0, |q_i| - q_max)^2"),
    InfoKey(
        "cost",
        "m",
        (),
        "step",
        "the constraint cost (Safety-Gymnasium's and OmniSafe's key): Delta times the excess of the peak "
        "commanded wheel speed over the (true) wheel limit (m/s x s), 0 within it",
    ),
    InfoKey("off_path", "", (), "step", "terminated: farther than max_distance from the virtual vehicle"),
    InfoKey("path_end", "", (), "step", "terminated: the virtual vehicle reached the end of an open path"),
)
STATE_KEYS = tuple(k.name for k in INFO_KEYS if k.when == "state")
RESET_KEYS = tuple(k.name for k in INFO_KEYS if k.when == "reset")
STEP_KEYS = tuple(k.name for k in INFO_KEYS if k.when == "step")


def speeds(u: Value, v: Value, k_s: Value, u_R: Value, xp: Namespace = NUMPY) -> tuple[Value, Value]:
    """``info["speed"]`` (the ground speed |(u, v)|, m/s) and ``info["virtual_vehicle_speed"]`` (k_s u_R, m/s)."""
    return xp.hypot(u, v), k_s * u_R


def state_info(
    x: Value, y: Value, theta: Value, s: Value, ev: LawEvaluation, u_feasible: Value, xp: Namespace = NUMPY
) -> dict[str, Any]:
    """The ``"state"`` keys at pose (x, y, theta) and arc length s, on arrays (the batched env).

    The single env builds the same keys on floats with :func:`float_info`.  ``x``, ``y``,
    ``theta`` and the errors are stacked into new arrays; pass a copy of ``s`` and ``u_feasible``.
    """
    return {
        "s": s,
        "pose": xp.stack((x, y, theta)),
        "tracking_errors": xp.stack((ev.x_e, ev.y_e, ev.theta_e)),
        "max_feasible_speed": u_feasible,
    }


def step_info(
    u_R: Value,
    ev: LawEvaluation,
    step: Advance,
    cost: StageCost,
    xp: Namespace = NUMPY,
) -> dict[str, Any]:
    """The ``"step"`` keys of a step on arrays (the batched env), except the episode-end keys.

    The step has forward velocity u_R from the state where ``ev`` was evaluated, moves as
    ``step`` (on a perturbed robot: with the wheel speeds and body velocity the controller
    believes, its nominal model's) and costs ``cost``; ``off_path`` and ``path_end``
    (:class:`EpisodeEnd`) are known only at the next state.  The single env builds the same
    keys on floats with :func:`float_info`.
    """
    _, _, _, _, commanded, applied, _, _, body = step  # unpacked: cheaper than named look-ups per step
    u, v, _ = body
    speed, virtual = speeds(u, v, ev.law.k_s, u_R, xp)
    return {
        "wheel_speeds_commanded": xp.stack(commanded),
        "wheel_speeds_applied": xp.stack(applied),
        "body_velocity": xp.stack(body),
        "saturated": cost.saturated,
        "speed": speed,
        "virtual_vehicle_speed": virtual,
        "action": u_R,
        "cost_tracking": cost.tracking,
        "cost_speed": cost.speed,
        "cost_wheel": cost.wheel,
        "cost": cost.constraint,
    }


def float_info(
    s: float,
    pose: np.ndarray,
    errors: np.ndarray,
    u_feasible: float,
    truth: dict[str, Any],
    commanded: np.ndarray | None = None,
    applied: np.ndarray | None = None,
    body: np.ndarray | None = None,
    u: float = 0.0,
    v: float = 0.0,
    u_R: float = 0.0,
    k_s: float = 0.0,
    action: float = 0.0,
    cost: StageCost | None = None,
    off_path: bool = False,
    path_end: bool = False,
    xp: Namespace = MATH,
) -> dict[str, Any]:
    """The single env's info: the keys of :func:`state_info` and :func:`step_info` on floats, in one dict.

    Args:
        s: the arc length in m.
        pose: the measured pose (3,), a new array (or a view of one made for this info).
        errors: the measured path-frame errors (3,), likewise.
        u_feasible: the largest feasible u_R in m/s at the state.
        truth: ``info["truth"]`` (:func:`float_truth`).
        commanded: the wheel speeds commanded, (3,) (None at reset, with ``cost``).
        applied: the wheel speeds applied as the controller believes them, (3,).
        body: the body velocity as the controller believes it, (3,).
        u: its u in m/s, as a float.
        v: its v in m/s, as a float.
        u_R: u_R acting over the step in m/s.
        k_s: the law's k_s at the sampling instant.
        action: the u_R chosen in m/s (under a delay it acts later).
        cost: the step's :class:`StageCost`; None at reset: the state keys only.
        off_path: :class:`EpisodeEnd`'s flags.
        path_end: likewise.
        xp: ``MATH`` (or the namespace that records it: :mod:`omr_gym.kernel`).

    Returns:
        A new dict, its keys in :data:`INFO_KEYS`' order (``"path"`` is the caller's).
    """
    if cost is None:
        return {"s": s, "pose": pose, "tracking_errors": errors, "max_feasible_speed": u_feasible, TRUTH_KEY: truth}
    speed, virtual = speeds(u, v, k_s, u_R, xp)
    tracking, cost_speed, wheel, saturated, constraint = cost  # unpacked: cheaper than five named look-ups
    return {
        "s": s,
        "pose": pose,
        "tracking_errors": errors,
        "max_feasible_speed": u_feasible,
        TRUTH_KEY: truth,
        "wheel_speeds_commanded": commanded,
        "wheel_speeds_applied": applied,
        "body_velocity": body,
        "saturated": saturated,
        "speed": speed,
        "virtual_vehicle_speed": virtual,
        "action": action,
        "cost_tracking": tracking,
        "cost_speed": cost_speed,
        "cost_wheel": wheel,
        "cost": constraint,
        "off_path": off_path,
        "path_end": path_end,
    }


def nominal_step_info(
    state: tuple[float, float, float, float],
    ev: LawEvaluation,
    u_feasible: float,
    step: Advance,
    cost: StageCost,
    u_R: float,
    k_s: float,
    action: float,
    off_path: bool,
    path_end: bool,
    q_max: float,
    wheel_distance: float,
    xp: Namespace = MATH,
) -> dict[str, Any]:
    """The single env's info after a step of the paper's robot, on floats (:func:`float_info`'s keys).

    ``state`` and ``ev`` are the new state and the law there; ``step``, ``cost``, ``u_R`` and
    ``k_s`` the step's motion, cost, forward velocity acting and the law's k_s at the
    sampling instant; ``action`` the u_R chosen; ``q_max`` and ``wheel_distance`` the robot's.
    Every array is a view of one new float64 array; the truth's arrays are the measured
    keys' own (shared, not copied: the measured state is the true one).
    """
    x, y, theta, s = state
    _, x_e, y_e, theta_e, _ = ev  # floats, unpacked (a tuple display is one instruction)
    _, _, _, _, (c1, c2, c3), (a1, a2, a3), _, _, (u, v, omega) = step
    a = xp.stack((x, y, theta, x_e, y_e, theta_e, c1, c2, c3, a1, a2, a3, u, v, omega, 1.0, 1.0, 1.0))
    pose, errors, commanded, applied, body, traction = a[:3], a[3:6], a[6:9], a[9:12], a[12:15], a[15:]
    truth = float_truth(pose, errors, q_max, wheel_distance, traction, applied, applied, applied, body, cost.saturated)
    return float_info(
        s,
        pose,
        errors,
        u_feasible,
        truth,
        commanded,
        applied,
        body,
        u,
        v,
        u_R,
        k_s,
        action,
        cost,
        off_path,
        path_end,
        xp,
    )


def float_truth(
    pose: np.ndarray,
    errors: np.ndarray,
    q_max: float,
    wheel_distance: float,
    traction: np.ndarray,
    applied: np.ndarray,
    motor: np.ndarray,
    effective: np.ndarray,
    body: np.ndarray,
    saturated: bool,
) -> dict[str, Any]:
    """The single env's ``info["truth"]``: a new dict of the :data:`TRUTH_FIELDS` in their order.

    The arrays are the caller's (new ones, or views of one made for this step; on the paper's
    robot the measured keys' own arrays, shared, not copied).
    """
    return {
        "pose": pose,
        "tracking_errors": errors,
        "q_max": q_max,
        "wheel_distance": wheel_distance,
        "traction": traction,
        "wheel_speeds_applied": applied,
        "wheel_speeds_motor": motor,
        "wheel_speeds_effective": effective,
        "body_velocity": body,
        "saturated": saturated,
    }


def truth_info(masks: np.ndarray | None = None, **values: Any) -> dict[str, Any]:
    """``info["truth"]`` from its :data:`TRUTH_FIELDS` given by name.

    Args:
        masks: None in the single env; in the batched env the (N,) boolean array to give
            every field as its ``"_" + field`` mask (Gymnasium's vector-info convention).
        **values: every field of :data:`TRUTH_FIELDS`, shapes as listed (with a leading N in
            the batched env).
    """
    if masks is None:
        return values
    values.update(dict.fromkeys(_TRUTH_MASKS, masks))
    return values
