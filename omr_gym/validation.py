"""Validators for settings given by users: one idiom for every module, and the settings' ranges.

Each returns the value converted to its Python type or raises ``ValueError`` with a one-line
message naming the setting.  Booleans and complex numbers are refused wherever a number is
expected (``q_max=True`` is a mistake, not 1.0).

:data:`RANGES` is the one table of the ranges in which the simulation is finite and
meaningful: every check of a bounded setting reads it (:func:`in_range`,
:func:`coordinates`), and docs/environment.md ("Ranges") shows it, with the derivation
(``tests/test_bounds.py`` checks that the two agree).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, fields, is_dataclass
from typing import Any, TypeVar

import numpy as np

__all__ = [
    "LENGTH_BOUND",
    "RANGES",
    "Range",
    "as_dataclass",
    "boolean",
    "boolean_mask",
    "coordinates",
    "finite_float",
    "in_range",
    "is_number",
    "non_negative_float",
    "non_negative_int",
    "positive_float",
    "positive_int",
    "real_array",
    "unit_interval",
]

T = TypeVar("T")


def is_number(value: Any) -> bool:
    """Whether ``value`` is a real number (Python or NumPy), booleans excluded."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))


def boolean(name: str, value: Any) -> bool:
    """``value`` as a bool; ``ValueError`` for anything but ``True``, ``False`` and NumPy booleans.

    ``1``, ``"yes"`` and ``None`` are refused: a switch is given as a boolean.
    """
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def finite_float(name: str, value: Any) -> float:
    """``value`` as a finite float; ``ValueError`` for non-numbers, booleans, NaN and inf.

    A 0-d or one-element NumPy array is accepted as its number.
    """
    if isinstance(value, np.ndarray) and value.size == 1 and value.dtype != np.bool_:
        value = value.reshape(()).item()
    if not is_number(value):
        raise ValueError(f"{name} must be a number, got {_one_line(value)}")
    try:
        v = float(value)
    except OverflowError:  # a Python int beyond the float range
        v = math.inf
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {_one_line(value)}")
    return v


def positive_float(name: str, value: Any) -> float:
    """``value`` as a finite float > 0."""
    v = finite_float(name, value)
    if v <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v


def non_negative_float(name: str, value: Any) -> float:
    """``value`` as a finite float >= 0."""
    v = finite_float(name, value)
    if v < 0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return v


def unit_interval(name: str, value: Any) -> float:
    """``value`` as a float in [0, 1]."""
    v = finite_float(name, value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must lie in [0, 1], got {value!r}")
    return v


def positive_int(name: str, value: Any) -> int:
    """``value`` as an int >= 1 (integral Python or NumPy integers only, no booleans)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def non_negative_int(name: str, value: Any) -> int:
    """``value`` as an int >= 0 (integral Python or NumPy integers only, no booleans)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
    return int(value)


def as_dataclass(cls: type[T], value: Any, name: str) -> T:
    """``value`` as an instance of the dataclass ``cls``.

    Accepted: the instance itself, a dict of its fields (unknown keys refused), or None
    for the defaults.
    """
    assert is_dataclass(cls)
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        valid = {f.name for f in fields(cls)}
        unknown = set(value) - valid
        if unknown:
            raise ValueError(f"unknown {name} fields {sorted(unknown)}; valid fields: {sorted(valid)}")
        return cls(**value)
    raise ValueError(f"{name} must be a {cls.__name__} or a dict of its fields, got {value!r}")


# --------------------------------------------------------------------------------------
# Ranges: where the simulation is finite and meaningful (docs/environment.md, "Ranges")
# --------------------------------------------------------------------------------------

#: Largest |coordinate| in m of a path's defining points (waypoints, a centre, a start) and
#: of a reset pose, and the largest path size: 1000 km, far beyond any path, where float64
#: still resolves 1.2e-10 m (docs/environment.md, "Ranges").
LENGTH_BOUND = 1e6


@dataclass(frozen=True)
class Range:
    """The values a setting may take, with its unit and why its ends lie where they do.

    Attributes:
        low: The smallest value (refused itself when ``low_open``).
        high: The largest value (refused itself when ``high_open``).
        unit: The unit of the values as the docs write it ("" for a pure number).
        why: One line: what the ends keep finite or meaningful (the derivation is in
            docs/environment.md, "Ranges").
        low_open: Whether ``low`` is excluded.
        high_open: Whether ``high`` is excluded.
        integer: Whether the values are whole numbers.
        shown: The interval as messages and the docs write it, where the two numbers
            would not say it (``"[0, pi]"``); empty: built from ``low`` and ``high``.
    """

    low: float
    high: float
    unit: str
    why: str
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    shown: str = ""

    def __contains__(self, value: object) -> bool:
        v: Any = value
        above = v > self.low if self.low_open else v >= self.low
        below = v < self.high if self.high_open else v <= self.high
        return bool(above and below)

    @property
    def interval(self) -> str:
        """The interval, ``"(0, 100]"``: a parenthesis for an excluded end."""
        if self.shown:
            return self.shown
        low, high = _number(self.low), _number(self.high)
        return f"{'(' if self.low_open else '['}{low}, {high}{')' if self.high_open else ']'}"

    def __str__(self) -> str:
        return f"{self.interval} {self.unit}".rstrip()


_DEG85 = 17.0 * math.pi / 36.0

#: The ranges of every bounded number the env takes, by setting (the docs' "Ranges" table).
#: Inside them every step is finite (float64), the observation fits float32 and the state
#: keeps its precision; the derivation is in docs/environment.md, "Ranges".
RANGES: dict[str, Range] = {
    "u_max": Range(
        1e-4,
        100.0,
        "m/s",
        "0.1 mm/s to above any mobile robot; with dt <= 10 s u_R moves the robot at most 1 km a step",
    ),
    "u_ref": Range(1e-4, 100.0, "m/s", "as u_max, and at most u_max"),
    "dt": Range(
        1e-6, 10.0, "s", "a 1 MHz to 0.1 Hz loop; from 1e-6 s the motor lag's 1 - exp(-dt / tau) keeps 9 digits"
    ),
    "Q": Range(0.0, 1e6, "1/m^2 or 1/rad^2", "errors below 1e8 m keep x^T Q x below 2e22"),
    "R": Range(0.0, 1e6, "(s/m)^2", "R (u_R - u_ref)^2 stays below 1e10"),
    "wheel_penalty": Range(
        0.0, 1e6, "(s/m)^2", "with q = u_R g, g bounded by the law, w sum_i (excess of q_i)^2 stays below 1e41"
    ),
    "max_distance": Range(
        1e-3, LENGTH_BOUND, "m", "the float32 observation bounds +-2 max_distance stay finite and apart"
    ),
    "priority_share": Range(0.0, 1.0, "", "a share of q_max"),
    "perturbation_scale": Range(0.0, 1e6, "", "a factor on every perturbation field; each scaled field is checked too"),
    "robot.q_max": Range(1e-4, 100.0, "m/s", "a wheel speed, as u_max"),
    "robot.wheel_distance": Range(
        1e-3, 10.0, "m", "a 1 mm to 10 m robot; a saturated rotation q_max / L_w stays below 2e5 rad/s"
    ),
    "robot.wheel_angle": Range(
        0.0,
        _DEG85,
        "rad",
        "up to 85 deg: P(0)'s 1 / (2 cos delta) stays below 6; at pi/2 two wheels are parallel, J singular",
        True,
        shown="(0, 17 pi/36]",
    ),
    "gains.k1": Range(0.0, 100.0, "1/m", "k_s = k1 x_e + cos sigma stays below 1e10 for errors below 1e8 m", True),
    "gains.k2": Range(0.0, 1.0, "", "arcsin's domain", True, True),
    "gains.k3": Range(0.0, 1e3, "1/m", "the orientation term k3 theta_e stays below 3.2e3 rad/m", True),
    "gains.eps": Range(1e-6, LENGTH_BOUND, "m", "y_e's round-off (4e-9 m at 2e7 m) stays below eps / 250"),
    "perturbation.delay_steps": Range(
        0, 20, "steps", "whole sampling periods (1 s at the paper's 0.05 s)", integer=True
    ),
    "perturbation.motor_time_constant": Range(0.0, 10.0, "s", "dt / tau >= 1e-7: the lag's factors keep 9 digits"),
    "perturbation.slip": Range(0.0, 1.0, "", "a traction factor in (0, 1]", high_open=True),
    "perturbation.battery_sag": Range(0.0, 1.0, "", "a positive true wheel limit", high_open=True),
    "perturbation.geometry_error": Range(0.0, 0.5, "", "the true wheel distance within [0.5, 1.5] L_w"),
    "perturbation.position_noise": Range(0.0, 10.0, "m", "GPS-grade sensing; the measured errors stay below 1e8 m"),
    "perturbation.heading_noise": Range(
        0.0, math.pi, "rad", "beyond pi the measured theta_e is uniform noise (wrapped)", shown="[0, pi]"
    ),
    "path size": Range(
        1e-3, LENGTH_BOUND, "m", "1 mm to 1000 km: s / L keeps its digits (at 1e300 m the observation is stuck at 0)"
    ),
    "random-curve roughness": Range(
        0.0, 1.0, "", "the radius R (1 + sum of harmonics) stays positive: the curve is simple", high_open=True
    ),
    "eight a / b": Range(0.4, 20.0, "", "t(s)'s table keeps within 2e-10 rad of its series; beyond, the error grows"),
    "path coordinate": Range(
        -LENGTH_BOUND,
        LENGTH_BOUND,
        "m",
        "float64 resolves 1.2e-10 m there; a spline through such points reaches ~2e7 m",
    ),
    "path angle": Range(-LENGTH_BOUND, LENGTH_BOUND, "rad", "wrap(theta - theta_d) resolves 2e-10 rad"),
    "waypoint smoothing": Range(0.0, 1e12, "m^2", "FITPACK's bound on the squared residuals: (1e6 m)^2"),
    "reset pose x, y": Range(-LENGTH_BOUND, LENGTH_BOUND, "m", "as the path's coordinates"),
    "reset pose theta": Range(-LENGTH_BOUND, LENGTH_BOUND, "rad", "as the path's angles"),
    "reset s": Range(-LENGTH_BOUND, LENGTH_BOUND, "m", "as the path's coordinates: s keeps 1.2e-10 m"),
    "reset errors x_e, y_e": Range(-LENGTH_BOUND, LENGTH_BOUND, "m", "as the reset pose"),
    "reset errors theta_e": Range(-LENGTH_BOUND, LENGTH_BOUND, "rad", "as the reset pose (theta_e is wrapped)"),
}


def in_range(name: str, value: Any, key: str | None = None) -> Any:
    """``value`` as a float (an int for a whole-number range) inside ``RANGES[key or name]``.

    Args:
        name: The setting as the message names it (``"ControlGains.k1"``).
        value: The value given.
        key: The setting's entry in :data:`RANGES`; None: ``name``.

    Returns:
        The value as a float, or an int for a whole-number range.

    Raises:
        ValueError: One line naming the setting and its range: a non-number, a boolean, a
            complex number, NaN, inf, or a value outside the range.
    """
    bounds = RANGES[name if key is None else key]
    if bounds.integer:
        if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{name} must be an integer, got {_one_line(value)}")
        v: float | int = int(value)
    else:
        v = finite_float(name, value)
    if v not in bounds:
        if bounds.low >= 0 and (v < 0 or (v == 0 and 0 not in bounds)):  # the sign is what is wrong
            sign = "non-negative" if 0 in bounds else "positive"
            raise ValueError(f"{name} must be {sign}, in {bounds}, got {_one_line(value)}")
        if bounds.integer and v > bounds.high:  # a count: its largest value is what is wrong
            raise ValueError(f"{name} must be at most {_number(bounds.high)}, in {bounds}, got {_one_line(value)}")
        raise ValueError(f"{name} must lie in {bounds}, got {_one_line(value)}")
    return v


def real_array(name: str, value: Any, message: str | None = None) -> np.ndarray:
    """``value`` as a float64 array of finite real numbers.

    Booleans are refused as a dtype and as elements (NumPy would silently read ``[True, 0.5]``
    as ``[1.0, 0.5]``), and so are complex numbers, strings, None, ragged nestings, NaN and inf.

    Args:
        name: The setting, for the default message.
        value: An array, or a (nested) list or tuple of numbers.
        message: The one-line message of the ``ValueError``; None: one naming ``name``.

    Raises:
        ValueError: ``message``.
    """
    text = message or f"{name} must be finite real numbers, got {_one_line(value)}"
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # ragged
        raise ValueError(text) from None
    if a.dtype.kind == "O":
        if not all(is_number(v) for v in a.flat):
            raise ValueError(text)
    elif a.dtype.kind not in "iuf":  # booleans, complex numbers, strings, dates
        raise ValueError(text)
    elif not isinstance(value, np.ndarray) and any(
        isinstance(v, (bool, np.bool_)) for v in np.asarray(value, dtype=object).flat
    ):
        raise ValueError(text)  # a boolean among numbers
    try:
        out = a.astype(float)
    except (OverflowError, TypeError, ValueError):  # Python ints beyond the float range
        raise ValueError(text) from None
    if not np.all(np.isfinite(out)):
        raise ValueError(text)
    return out


def coordinates(name: str, value: Any, key: str, message: str | None = None) -> np.ndarray:
    """``value`` as a float64 array of real numbers each inside ``RANGES[key]``.

    Args:
        name: The setting as the message names it (``"waypoints"``).
        value: The numbers (waypoints, a centre, a pose).
        key: The entry of :data:`RANGES` that bounds every number.
        message: The message for what is not real numbers (:func:`real_array`).

    Raises:
        ValueError: What :func:`real_array` refuses, or one line naming the setting, its
            range and the first number outside it.
    """
    a = real_array(name, value, message)
    bounds = RANGES[key]
    outside = [float(v) for v in a.flat if v not in bounds]
    if outside:
        raise ValueError(f"{name} must lie in {bounds}, got {outside[0]!r}")
    return a


def boolean_mask(name: str, value: Any, n: int) -> np.ndarray:
    """``value`` as ``n`` booleans, a bool array of shape (n,).

    Accepted: NumPy or Python booleans, or the numbers 0 and 1; refused: strings, None,
    other numbers and any other shape.

    Raises:
        ValueError: One line naming the setting.
    """
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):  # ragged
        raise ValueError(f"{name} must be {n} booleans, got {_one_line(value)}") from None
    if a.dtype != np.bool_ and (a.dtype.kind not in "iuf" or not np.all((a == 0) | (a == 1))):
        raise ValueError(f"{name} must be {n} booleans (True/False, or 1/0), got {_one_line(value)}")
    if a.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {a.shape}")
    return a.astype(bool)


def _number(value: float) -> str:
    """A bound as the docs write it: 100, 0.001, 1e6, 1e-6."""
    return re.sub(r"e([+-])0*(\d)", lambda m: "e" + ("-" if m.group(1) == "-" else "") + m.group(2), f"{value:g}")


def _one_line(value: Any, width: int = 120) -> str:
    """``repr(value)`` on one line (a long NumPy array's repr wraps), cut to ``width`` characters."""
    text = " ".join(repr(value).split())
    return text if len(text) <= width else text[: width - 3] + "..."
