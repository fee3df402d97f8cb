"""Array namespaces shared by the simulator (NumPy) and the MPC model (CasADi).

The maths in :mod:`omr_gym.robot`, :mod:`omr_gym.control_law` and :mod:`omr_gym.dynamics`
is written once against the small set of operations below and evaluated on Python floats
(the single env), NumPy arrays (the batched env, the metrics) or CasADi symbols (the MPC's
prediction model).  That is what keeps the prediction and the simulation from drifting apart.
"""

from __future__ import annotations

import math
import operator
from typing import TYPE_CHECKING, Any

import numpy as np

__all__ = [
    "MATH",
    "NUMPY",
    "Columns",
    "Namespace",
    "Triple",
    "Value",
    "casadi_ops",
    "columns",
    "new_named",
    "wrap_angle",
]


class Namespace:
    """One of :data:`NUMPY`, :data:`MATH` or :func:`casadi_ops`: the operations the maths is written against.

    A plain class, not ``types.SimpleNamespace``: the interpreter specialises attribute
    look-ups on its instances (``xp.sin``: ~12 ns against ~29 ns on Python 3.11), and the
    formulas make some thirty of them in a step of the single env.
    """

    name: str

    def __init__(self, **operations: Any) -> None:
        self.__dict__.update(operations)

    def __repr__(self) -> str:
        return f"Namespace(name={self.name!r})"

    if TYPE_CHECKING:  # for the checker only: a real __getattr__ would stop the specialisation

        def __getattr__(self, operation: str) -> Any: ...


#: A backend-generic value: a Python float, a NumPy array or a CasADi symbol (SX/MX).
#: CasADi ships no type information, so a checker sees this as ``Any``; it documents intent.
Value = Any

#: Three backend-generic values: wheel speeds (q1, q2, q3) or a body velocity (u, v, omega).
Triple = tuple[Value, Value, Value]

NUMPY = Namespace(
    name="numpy",
    sin=np.sin,
    cos=np.cos,
    arcsin=np.arcsin,
    arctan2=np.arctan2,
    sqrt=np.sqrt,
    abs=np.abs,
    floor=np.floor,
    ceil=np.ceil,
    where=np.where,
    maximum=np.maximum,
    minimum=np.minimum,
    max3=lambda a, b, c: np.maximum(np.maximum(a, b), c),
    logical_not=np.logical_not,
    stack=lambda values: _stack_columns(values),
    hypot=np.hypot,
    take=lambda table, index: table.take(index, axis=-1),  # a table look-up: entries along its last axis
    columns=lambda array: columns(array),  # the columns of an (N, k) array (dynamics' saturated speeds)
)

_FLOAT64 = np.dtype(float)
_FLOAT32 = np.dtype(np.float32)


class Columns(tuple):
    """The columns of one float64 array (..., k) as a tuple of k views, the array itself as ``stacked``.

    A :data:`Triple` like any other (it unpacks into its views); :data:`NUMPY`'s ``stack`` of it
    is a copy of ``stacked``, the same numbers as stacking the views again, in one call.  Made
    by :func:`columns` where an array has just been split into its columns (the saturation's
    output in :func:`omr_gym.dynamics.drive_wheels`), so that the batched env's info stacks
    them back with one copy instead of an allocation and k column assignments.
    """

    stacked: np.ndarray


def columns(array: np.ndarray) -> Columns:
    """The columns of a float64 array (..., k): views ``array[..., j]`` that remember ``array`` (:class:`Columns`)."""
    array = np.ascontiguousarray(array, _FLOAT64)  # (itself when already so: the saturation's arrays are)
    if array.ndim == 2:  # the batched env's (N, k): a[:, j] (no Ellipsis)
        out = tuple.__new__(Columns, [array[:, j] for j in range(array.shape[1])])
    else:
        out = tuple.__new__(Columns, [array[..., j] for j in range(array.shape[-1])])
    out.stacked = array
    return out


def _stack_columns(values: Any) -> np.ndarray:
    """``np.stack(np.broadcast_arrays(*values), axis=-1)``: a new float64 array, values as its last axis.

    Written as a loop of column assignments, which is several times quicker for the batched
    env's few (N,) arrays and scalars than stacking broadcast views; a copy of the array
    that :class:`Columns` are the columns of.
    """
    if type(values) is Columns:
        return values.stacked.copy()
    first = values[0]
    if isinstance(first, np.ndarray) and first.ndim == 1:  # the batched env's (N,) arrays: out[:, j], no Ellipsis
        out = np.empty((first.shape[0], len(values)))
        try:
            for j, v in enumerate(values):
                out[:, j] = v
            return out
        except ValueError:  # shapes that only broadcast together
            pass
    out = np.empty((*np.shape(first), len(values)))
    try:  # the usual case: every value has the first one's shape
        for j, v in enumerate(values):
            out[..., j] = v
    except ValueError:  # a scalar first, or shapes that only broadcast together
        out = np.empty((*np.broadcast_shapes(*(np.shape(v) for v in values)), len(values)))
        for j, v in enumerate(values):
            out[..., j] = v
    return out


def _maximum(a: Value, b: Value) -> Value:
    """``max(a, b)`` exactly: ``a`` unless ``b > a`` (NaNs and signed zeros as builtin ``max``)."""
    return b if b > a else a


def _minimum(a: Value, b: Value) -> Value:
    """``min(a, b)`` exactly (``a`` unless ``b < a``)."""
    return b if b < a else a


def _stack(values: Any) -> np.ndarray:
    """A new float64 array of the values (a dtype object, passed by position: the quickest call)."""
    return np.array(values, _FLOAT64)


#: Python floats: the single env's fast path (a NumPy ufunc on a 0-d array costs ~1 us).
#: Two-argument ``max``/``min`` and ``functools.partial(np.array, dtype=float)`` are C calls,
#: but slow ones (an argument tuple; a keyword merge): on Python 3.11 the small functions
#: above return the same objects faster (timeit: ~30 ns against ~100 ns for ``max``, ~210 ns
#: against ~400 ns for the array of three floats).
MATH = Namespace(
    name="math",
    sin=math.sin,
    cos=math.cos,
    arcsin=math.asin,
    arctan2=math.atan2,
    sqrt=math.sqrt,
    abs=abs,
    floor=math.floor,
    ceil=math.ceil,
    where=lambda cond, a, b: a if cond else b,
    maximum=_maximum,
    minimum=_minimum,
    max3=max,  # one C call: the same as _maximum(_maximum(a, b), c), NaNs and signed zeros included
    logical_not=operator.not_,
    stack=_stack,
    hypot=math.hypot,
    index=int,  # floats only: a table look-up's interval
    take=operator.getitem,  # floats only: an entry of a list
    float32=lambda values: np.array(values, _FLOAT32),  # floats only: an observation
)

_CASADI = None


def casadi_ops() -> Namespace:
    """The CasADi namespace with the same names as :data:`NUMPY` (imported lazily)."""
    global _CASADI
    if _CASADI is None:
        import casadi as ca

        _CASADI = Namespace(
            name="casadi",
            sin=ca.sin,
            cos=ca.cos,
            arcsin=ca.asin,
            arctan2=ca.atan2,
            sqrt=ca.sqrt,
            abs=ca.fabs,
            floor=ca.floor,
            ceil=ca.ceil,
            where=ca.if_else,
            maximum=ca.fmax,
            minimum=ca.fmin,
            max3=lambda a, b, c: ca.fmax(ca.fmax(a, b), c),
            logical_not=ca.logic_not,
            stack=lambda values: ca.vertcat(*values),
            hypot=lambda a, b: ca.sqrt(a * a + b * b),
        )
    return _CASADI


#: ``new_named(Cls, (a, b, ...))`` is ``Cls(a, b, ...)`` for a NamedTuple ``Cls`` at half the
#: cost (~110 ns against ~230 ns: it skips the class's generated Python ``__new__``).  It does
#: not count the values, so the named results built at every step use it with every field
#: listed in order (tests/test_backend.py checks their lengths).
new_named = tuple.__new__

_PI = np.pi
_TWO_PI = 2.0 * np.pi  # the same float as the product written out, computed once


def wrap_angle(angle: Value, xp: Namespace = NUMPY) -> Value:
    """Wrap an angle in rad into (-pi, pi] (paper Eq. 7 uses the wrapped theta_e)."""
    return angle - _TWO_PI * xp.ceil((angle - _PI) / _TWO_PI)
