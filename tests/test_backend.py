"""The float namespace's fast helpers return exactly what the builtins they replace return."""

from __future__ import annotations

import itertools
import math

import numpy as np

from omr_gym.backend import MATH, NUMPY, wrap_angle

EDGE = (0.0, -0.0, 1.0, -1.0, 0.3, 1e-300, math.inf, -math.inf, math.nan, np.float64(0.3), np.float64(-0.0), 2)


def _same(a: object, b: object) -> bool:
    """The same object, or floats equal bit for bit (NaN and the sign of zero included)."""
    if a is b:
        return True
    return type(a) is type(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()


def test_maximum_and_minimum_are_builtin_max_and_min_of_two() -> None:
    for a, b in itertools.product(EDGE, repeat=2):
        assert _same(MATH.maximum(a, b), max(a, b)), (a, b)
        assert _same(MATH.minimum(a, b), min(a, b)), (a, b)


def test_stack_gives_a_new_float64_array() -> None:
    values = (1, np.float64(2.5), -0.0)
    out = MATH.stack(values)
    assert out.dtype == np.float64 and out.shape == (3,) and out.flags.owndata
    assert out.tobytes() == np.array(values, dtype=float).tobytes()
    assert MATH.stack(values) is not out


def test_wrap_angle_is_the_same_float_on_every_backend() -> None:
    angles = np.linspace(-20.0, 20.0, 4001)
    expected = angles - 2.0 * np.pi * np.ceil((angles - np.pi) / (2.0 * np.pi))  # the formula written out
    assert wrap_angle(angles, NUMPY).tobytes() == expected.tobytes()
    assert [wrap_angle(float(a), MATH) for a in angles] == expected.tolist()
