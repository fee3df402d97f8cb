"""Validators for settings given by users: one idiom for every module.

Each returns the value converted to its Python type or raises ``ValueError`` with a one-line
message naming the setting.  Booleans are refused wherever a number is expected
(``q_max=True`` is a mistake, not 1.0).
"""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass
from typing import Any, TypeVar

import numpy as np

__all__ = [
    "as_dataclass",
    "boolean",
    "finite_float",
    "is_number",
    "non_negative_float",
    "non_negative_int",
    "positive_float",
    "positive_int",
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
        raise ValueError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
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
