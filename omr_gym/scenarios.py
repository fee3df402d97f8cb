"""Starting states: the paper's named starts (Section 5), the random start and reset options.

``"paper"`` is the paper's start reconciled with its Table 1; ``"paper-literal"`` is the
text read literally.  They differ only in the initial orientation: the text gives
theta(0) = pi/4 with theta_d = 3 pi / 2, so |theta_e(0)| = 3 pi / 4, but Table 1's
orientation figures (MSE 0.0027, ISE 3.25 for NC) fit |theta_e(0)| = pi / 4 exactly: with
explicit Euler theta_e shrinks by (1 - k3 u_ref Delta) = 0.9 per step, so
ISE = (pi/4)^2 / (1 - 0.81) = 3.2466, while 3 pi / 4 gives 29.2.  See docs/reproduction.md.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from omr_gym.backend import MATH
from omr_gym.control_law import pose_from_errors
from omr_gym.paths import Path, PathFrame
from omr_gym.validation import RANGES, coordinates, finite_float, in_range, real_array

__all__ = [
    "RANDOM_START",
    "RESET_OPTIONS",
    "SCENARIOS",
    "Scenario",
    "check_arc_length",
    "check_reset_options",
    "float_frame",
    "initial_state",
]

#: Half-widths of the uniform random start error: |x_e| <= 0.4 m, |y_e| <= 0.7 m, |theta_e| <= pi/2.
RANDOM_START = {"x_e": 0.4, "y_e": 0.7, "theta_e": math.pi / 2}
#: The keys ``reset(options=...)`` accepts.
RESET_OPTIONS = ("scenario", "pose", "errors", "s")
#: Largest |coordinate| of a pose given to reset, in m (and |theta| in rad, |s| in m): far
#: beyond any path, still far from overflow (``omr_gym.validation.RANGES``).
POSE_BOUND = RANGES["reset pose x, y"].high

#: A start (x, y, theta, s0) in m, m, rad, m.
State = tuple[float, float, float, float]


@dataclass(frozen=True)
class Scenario:
    """A fixed start.

    The robot position (x, y) in m, the virtual vehicle's s0 in m, and the orientation
    either absolute (``theta``, rad) or relative to theta_d(s0) (``theta_e``).
    """

    name: str
    x: float
    y: float
    s0: float
    theta: float | None
    theta_e: float | None
    description: str

    def initial_theta(self, theta_d0: float) -> float:
        """theta(0) in rad for a path whose desired orientation at s0 is ``theta_d0``."""
        if self.theta is not None:
            return self.theta
        assert self.theta_e is not None
        return theta_d0 + self.theta_e


SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario(
        "paper",
        -0.75,
        0.1,
        0.0,
        None,
        -math.pi / 4,
        "Section 5 start (-0.75, 0.1) at s0 = 0, theta(0) = theta_d - pi/4 so that "
        "theta_e(0) = -pi/4 as Table 1 implies",
    ),
    "paper-literal": Scenario(
        "paper-literal",
        -0.75,
        0.1,
        0.0,
        math.pi / 4,
        None,
        "Section 5 read literally: theta(0) = pi/4 with theta_d = 3 pi/2 (theta_e(0) = 3 pi/4)",
    ),
}


def check_reset_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """A validated copy of the reset options (``"pose"``, ``"errors"`` float tuples, ``"s"`` a float).

    Every bad option raises ``ValueError`` here, before a reset changes anything
    (generator, path or state).  A pose or s beyond +-1e6 (m, m, rad; m) is refused
    (docs/environment.md, "Ranges"), and so are booleans and complex numbers, and
    ``"errors"`` beside ``"pose"`` or a named scenario (each fixes the start another way).
    """
    if options is not None and not isinstance(options, Mapping):
        raise ValueError(f"reset options must be a dict (keys {RESET_OPTIONS}), got {options!r}")
    options = {} if options is None else dict(options)
    unknown = set(options) - set(RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; valid keys: {RESET_OPTIONS}")
    scenario = options.get("scenario")
    choices = [*SCENARIOS, "random"]
    if scenario is not None and not (isinstance(scenario, str) and scenario in choices):
        kind = "" if isinstance(scenario, str) else f" (a scenario is a str, not a {type(scenario).__name__})"
        raise ValueError(f"unknown scenario {scenario!r}{kind}; valid choices: {choices}")
    if "s" in options:
        s = finite_float("s", options["s"])  # "s must be a number", then its range under its option's name
        options["s"] = in_range("options['s']", s, "reset s")
    if "pose" in options:
        options["pose"] = _pose(options["pose"])
    if "errors" in options:
        if "pose" in options or scenario in SCENARIOS:
            other = "'pose'" if "pose" in options else f"scenario {scenario!r}"
            raise ValueError(f"options['errors'] and {other} both fix the start: give one of them")
        options["errors"] = _errors(options["errors"])
    return options


def _errors(value: Any) -> tuple[float, float, float]:
    """(x_e, y_e, theta_e) in m, m, rad: three finite real numbers (no booleans, no complex numbers) in range."""
    message = f"options['errors'] must be three finite numbers (x_e, y_e, theta_e), got {value!r}"
    e = real_array("options['errors']", value, message)
    if e.shape != (3,):
        raise ValueError(message)
    x_e, y_e = (in_range("options['errors']", float(v), "reset errors x_e, y_e") for v in e[:2])
    theta_e = in_range("options['errors']", float(e[2]), "reset errors theta_e")
    return x_e, y_e, theta_e


def _pose(value: Any) -> tuple[float, float, float]:
    """(x, y, theta) in m, m, rad: three finite real numbers (no booleans, no complex numbers) in range."""
    message = f"options['pose'] must be three finite numbers (x, y, theta), got {value!r}"
    p = real_array("options['pose']", value, message)
    if p.shape != (3,):
        raise ValueError(message)
    x, y = coordinates("options['pose']", p[:2], "reset pose x, y")  # the unit says which: m
    theta = in_range("options['pose']", float(p[2]), "reset pose theta")  # rad
    return float(x), float(y), theta


def float_frame(path: Path, s: float) -> PathFrame:
    """The path's frame at arc length s (m) as floats, evaluated as the batched env evaluates it (NumPy)."""
    x, y, phi, kappa, theta_d, dtheta_d = (float(v) for v in path.frame(np.array(s)))
    return PathFrame(x, y, phi, kappa, theta_d, dtheta_d)


def check_arc_length(options: dict[str, Any], path: Path) -> None:
    """Refuse an ``options["s"]`` outside [0, L] on an open path (``ValueError``)."""
    if "s" in options and not path.closed and not 0.0 <= options["s"] <= path.length:
        raise ValueError(f"options['s'] must lie on the open path, in [0, {path.length:g}] m, got {options['s']!r}")


def initial_state(path: Path, rng: np.random.Generator, options: dict[str, Any]) -> State:
    """The start (x, y, theta, s0) in m, m, rad, m for checked reset ``options``.

    A named scenario fixes it; otherwise s0 and the error are drawn from ``rng`` (the env
    docstring, "Starting State"); ``"pose"`` and ``"s"`` override either (with ``"s"`` alone
    the random error is drawn around the given s), and ``"errors"`` replaces the drawn error
    (x_e, y_e, theta_e) at s0.  The draws are made whatever the options, so a seed's stream
    is the same with and without them.
    """
    scenario = options.get("scenario")
    if scenario in SCENARIOS:
        sc = SCENARIOS[scenario]
        s0 = sc.s0
        theta_d0 = path.frame(s0, MATH).theta_d
        pose = (sc.x, sc.y, sc.initial_theta(theta_d0))
    else:
        L = path.length
        s0 = float(rng.uniform(0.0, L if path.closed else 0.3 * L))  # drawn always: same stream
        if "s" in options:  # the random error is drawn around the arc length asked for
            s0 = options["s"]
        frame = float_frame(path, s0)
        ex, ey, et = (rng.uniform(-w, w) for w in RANDOM_START.values())
        if "errors" in options:
            ex, ey, et = options["errors"]
        pose = pose_from_errors(frame, ex, ey, et, MATH)
    if "s" in options:
        s0 = options["s"]
    if "pose" in options:
        pose = options["pose"]
    return float(pose[0]), float(pose[1]), float(pose[2]), float(s0)
