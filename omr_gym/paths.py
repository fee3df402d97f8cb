"""Reference paths parameterised by arc length s (paper Section 3 and Eq. 14).

Every path is a smooth planar curve c(t) with analytic derivatives in its own parameter t,
plus a monotone map t(s) from arc length to that parameter.  :meth:`Path.frame` returns
everything the control law and the observation need at arc length s: the virtual vehicle's
position (x_d, y_d), the tangent angle phi_d(s), the curvature kappa(s), the desired
orientation theta_d(s) and d theta_d / ds.

The same :meth:`Path.frame` runs on NumPy arrays (simulation) and on CasADi symbols (the
MPC's prediction model).  Closed analytic curves store t(s) as a truncated Fourier series of
its periodic part (exponentially accurate for an analytic curve with non-vanishing speed,
computed spectrally from the speed in a fraction of a millisecond, docs/paths.md), so the
MPC can use CasADi's fast SX graphs; waypoint splines use B-splines, which CasADi
evaluates in MX graphs.  No path uses finite differences of sampled points.
"""

from __future__ import annotations

import functools
import math
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from omr_gym.backend import NUMPY, new_named
from omr_gym.validation import (
    RANGES,
    boolean,
    coordinates,
    in_range,
    is_number,
    positive_float,
    positive_int,
    real_array,
)

__all__ = [
    "Circle",
    "ConstantOrientation",
    "FigureEight",
    "FunctionOrientation",
    "Line",
    "Orientation",
    "Path",
    "PathFrame",
    "StarCurve",
    "TangentOrientation",
    "WaypointPath",
    "random_closed_curve",
    "waypoint_array",
]

#: The built-in paths' names (:mod:`omr_gym.path_spec` builds them from a spec).
PATH_NAMES = ("eight", "circle", "line", "random")


class PathFrame(NamedTuple):
    """The virtual vehicle's reference at arc length s (SI units: m, rad, 1/m, rad/m).

    Each field has the type of s: a float, a NumPy array or a CasADi expression.
    """

    x: Any
    y: Any
    phi: Any
    kappa: Any
    theta_d: Any
    dtheta_d: Any


# --------------------------------------------------------------------------------------
# Desired orientation theta_d(s)
# --------------------------------------------------------------------------------------


class Orientation(ABC):
    """The desired robot orientation theta_d(s) and its derivative d theta_d / ds."""

    @abstractmethod
    def __call__(self, s, phi, kappa, xp=NUMPY) -> tuple[object, object]:
        """Return (theta_d, d theta_d / ds) in rad and rad/m at arc length s."""


class ConstantOrientation(Orientation):
    """theta_d(s) = value in rad, within +-1e6 (the paper uses 3 pi / 2)."""

    def __init__(self, value: float = 1.5 * math.pi) -> None:
        self.value = in_range("theta_d", value, "path angle")

    def __call__(self, s, phi, kappa, xp=NUMPY):
        """(theta_d, d theta_d / ds) = (the constant, 0)."""
        zero = 0.0 * s  # of the type and shape of s (NaN where s is)
        return zero + self.value, zero

    def __repr__(self) -> str:
        return f"ConstantOrientation({self.value!r})"


class TangentOrientation(Orientation):
    """theta_d(s) = phi_d(s) + offset: the robot faces along the path, turned by ``offset`` rad (within +-1e6)."""

    def __init__(self, offset: float = 0.0) -> None:
        self.offset = in_range("TangentOrientation offset", offset, "path angle")

    def __call__(self, s, phi, kappa, xp=NUMPY):
        """(theta_d, d theta_d / ds) = (phi_d + offset, kappa)."""
        return phi + self.offset, kappa

    def __repr__(self) -> str:
        return f"TangentOrientation(offset={self.offset!r})"


class FunctionOrientation(Orientation):
    """theta_d(s) and d theta_d / ds given as user functions of s.

    Both functions receive s (a NumPy array, or a CasADi symbol when the MPC builds its
    model) and must use only arithmetic and NumPy ufuncs that CasADi also implements
    (``np.sin``, ``np.cos``, ...), for example ``lambda s: 0.3 * np.sin(s)``.
    """

    def __init__(self, theta_d: Callable[[object], object], dtheta_d_ds: Callable[[object], object]) -> None:
        if not (callable(theta_d) and callable(dtheta_d_ds)):
            raise ValueError("FunctionOrientation needs two callables: theta_d(s) and dtheta_d_ds(s)")
        self.theta_d = theta_d
        self.dtheta_d_ds = dtheta_d_ds

    def __call__(self, s, phi, kappa, xp=NUMPY):
        """(theta_d, d theta_d / ds) from the two functions of s."""
        if xp.name != "casadi":
            return self.theta_d(s) + 0.0 * s, self.dtheta_d_ds(s) + 0.0 * s
        # NumPy ufuncs on CasADi symbols are the documented way to write these functions;
        # CasADi 3.8 warns that it will change how it returns them, which does not apply
        # to the scalar symbols used here.
        with warnings.catch_warnings():
            warnings.filterwarnings(
                "ignore", message="(?s).*numpy function was called on a casadi value", category=FutureWarning
            )
            return self.theta_d(s) + 0.0 * s, self.dtheta_d_ds(s) + 0.0 * s


def _as_orientation(orientation) -> Orientation:
    if orientation is None:
        return ConstantOrientation()
    if isinstance(orientation, Orientation):
        return orientation
    if is_number(orientation):
        return ConstantOrientation(float(orientation))
    if callable(orientation):
        raise ValueError(
            "a callable orientation needs its derivative too: pass FunctionOrientation(theta_d, dtheta_d_ds)"
        )
    raise ValueError(
        "orientation must be a number (constant theta_d in rad), ConstantOrientation, "
        f"TangentOrientation or FunctionOrientation, got {orientation!r}"
    )


# --------------------------------------------------------------------------------------
# Arc length
# --------------------------------------------------------------------------------------

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(12)


def _cumulative_arc_length(speed: Callable[[np.ndarray], np.ndarray], edges: np.ndarray):
    """Arc length at each edge of a panel grid, Gauss-Legendre (12 nodes) in every panel."""
    a, b = edges[:-1], edges[1:]
    half = 0.5 * (b - a)
    nodes = (0.5 * (a + b))[:, None] + half[:, None] * _GL_NODES[None, :]
    panel = half * (speed(nodes) @ _GL_WEIGHTS)
    return np.concatenate([[0.0], np.cumsum(panel)])


def _invert_arc_length(speed, edges, cumulative, s_targets, iterations: int = 6):
    """Curve parameters t with s(t) = s_targets, by Newton steps inside each panel."""
    idx = np.clip(np.searchsorted(cumulative, s_targets, side="right") - 1, 0, len(edges) - 2)
    t0 = edges[idx]
    t = np.interp(s_targets, cumulative, edges)
    for _ in range(iterations):
        half = 0.5 * (t - t0)
        nodes = (0.5 * (t + t0))[:, None] + half[:, None] * _GL_NODES[None, :]
        s_t = cumulative[idx] + half * (speed(nodes) @ _GL_WEIGHTS)
        t = t - (s_t - s_targets) / speed(t)
    return t


def _power_sums(z: np.ndarray, count: int) -> np.ndarray:
    """sum_j z_j^k for k = 1..count: powers by running products in blocks, summed by a matrix product.

    NumPy's complex ``exp`` and ``cumprod`` are scalar loops; a few vector products are not.
    """
    block = max(2, math.isqrt(count) + 1)
    rows = count // block + 1
    low = np.empty((block, z.size), dtype=complex)
    low[0] = 1.0
    for r in range(1, block):
        np.multiply(low[r - 1], z, out=low[r])
    step = low[-1] * z
    high = np.empty((rows, z.size), dtype=complex)
    high[0] = 1.0
    for m in range(1, rows):
        np.multiply(high[m - 1], step, out=high[m])
    return (high @ low.T).ravel()[1 : count + 1]  # entry m * block + r holds sum z^(m block + r)


#: The most nodes :class:`_FourierMap` samples the speed at before it gives up refining.
_MAX_NODES = 1 << 16
#: Samples per period of the curvature in t before the peaks are refined.
_CURVATURE_SAMPLES = 1024
#: Relative band above the curvature bound where random_closed_curve decides as it always did.
_BOUND_MARGIN = 1e-5


def _arc_length_series(speed, period: float, tol: float, nodes: int):
    """The Fourier coefficients c_k of t(s) - (T / L) s from the speed at ``nodes`` points.

    Doubles the nodes until the speed's spectrum and the upper half of the c_k have died
    out (see :class:`_FourierMap`).  Returns (nodes used, mean speed, q(0), c, 2 |c|).
    """
    n = nodes
    while True:
        t = np.arange(n) * (period / n)
        spectrum = np.fft.rfft(speed(t)) / n
        mean_speed = float(spectrum[0].real)
        # s(t) = mean_speed t + q(t), the speed's harmonics integrated term by term
        q_spectrum = np.zeros_like(spectrum)
        harmonics = np.arange(1, spectrum.size - 1)
        q_spectrum[1:-1] = spectrum[1:-1] * (n * period / (2j * math.pi)) / harmonics
        q = np.fft.irfft(q_spectrum, n)
        length = mean_speed * period
        phase = (2.0 * math.pi / length) * (mean_speed * t + q - q[0])  # w s(t_j)
        count = n // 4
        c = _power_sums(np.cos(phase) - 1j * np.sin(phase), count) * (period / (2j * math.pi * n))
        c /= np.arange(1, count + 1)
        amplitude = 2.0 * np.abs(c)
        # resolved: the speed's spectrum has died out, and so has the upper half of c_k
        resolved = (
            np.max(np.abs(spectrum[n // 4 :])) <= 1e-15 * mean_speed and np.max(amplitude[count // 2 :]) <= tol * period
        )
        if resolved or n >= _MAX_NODES:
            break
        n *= 2
    if not resolved:
        warnings.warn(
            f"t(s) is not resolved to {tol:g} rad with {n} nodes; is the speed nearly zero?",
            RuntimeWarning,
            stacklevel=3,
        )
    return n, mean_speed, float(q[0]), c, amplitude


class _FourierMap:
    """t(s) = (T / L) s + a_0 + sum_k a_k cos(k w s) + b_k sin(k w s), w = 2 pi / L, on a closed curve.

    Built from the speed |c'(t)| at ``nodes`` points evenly spaced in t (doubled until
    resolved), without inverting s(t): the speed's FFT gives L and, integrated term by term,
    s(t) = (L / T) t + q(t) - q(0) with q periodic of zero mean.  Integrating by parts turns
    the coefficients of the periodic part r(s) = t(s) - (T / L) s into integrals over the
    curve parameter,

        c_k = (1 / L) int_0^L r(s) exp(-i k w s) ds = 1 / (2 pi i k) int_0^T exp(-i k w s(t)) dt,

    and a_0 = c_0 = (T / L) q(0).  Both integrands are periodic and analytic in t, so the
    trapezoidal rule on the nodes converges exponentially (the coefficients agree with a
    panel quadrature, Newton inversion and a 2048-sample FFT of t(s) to ~1e-15).  Harmonics with
    sqrt(a_k^2 + b_k^2) <= ``tol`` T are dropped (symmetric curves, like the eight, have
    whole families of vanishing ones), so that an evaluation costs as few terms as possible.
    Floats and NumPy arrays read t(s) from a cubic Hermite table of the series (built on
    first use, so the MPC and rejected random curves never pay for it); CasADi symbols get
    the series itself.
    """

    def __init__(self, speed, period: float, tol: float = 1e-13, table_size: int = 16384, nodes: int = 512):
        self.period = float(period)
        n, mean_speed, q0, c, amplitude = _arc_length_series(speed, self.period, tol, int(nodes))
        self.length = mean_speed * self.period
        self.nodes = n
        keep = np.nonzero(amplitude > tol * self.period)[0]
        self.a0 = float(q0 / mean_speed)
        self.k = (keep + 1).astype(float)
        self.a = 2.0 * c.real[keep]
        self.b = -2.0 * c.imag[keep]
        self._c = self.a - 1j * self.b  # t = Re(sum c_k exp(i k w s)) for NumPy evaluation
        # The table's size: the smallest power of two whose cubic Hermite error bound
        # h^4 / 384 max |d^4 t / ds^4| is within tol, at most table_size (the eight needs
        # all 16384 nodes, most random curves 8192).
        w = 2.0 * math.pi / self.length
        fourth = float(np.sum(np.hypot(self.a, self.b) * (self.k * w) ** 4))
        size = 1024
        while size < table_size and (self.length / size) ** 4 / 384.0 * fourth > tol:
            size *= 2
        self._size = min(size, int(table_size))
        self._h = self.length / self._size
        self._array_steps = (np.array(self._h), np.array(self._size - 1, dtype=np.int64))  # h and size - 1
        self._table: tuple[np.ndarray, np.ndarray] | None = None
        self._intervals: np.ndarray | None = None  # (4, size): each interval's end values and slopes
        self._value_list: list[float] | None = None  # the table as lists, for floats
        self._slope_list: list[float] | None = None

    def series(self, s, xp=NUMPY):
        """t(s) from the Fourier series itself (CasADi symbols or NumPy arrays)."""
        w = 2.0 * math.pi / self.length
        t = self.period / self.length * s + self.a0
        if self.k.size == 0:
            return t
        if xp.name == "casadi":
            import casadi as ca  # CasADi: only the MPC's symbolic paths need it

            arg = (w * s) * ca.DM(self.k)
            return t + ca.dot(ca.DM(self.a), xp.cos(arg)) + ca.dot(ca.DM(self.b), xp.sin(arg))
        arg = np.multiply.outer(np.asarray(s, dtype=float) * (1j * w), self.k)
        return t + (np.exp(arg) @ self._c).real

    @property
    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """Values and scaled slopes h dt/ds of the series at the table's nodes s = i h, i = 0..size."""
        if self._table is None:
            # Nodes of a cubic Hermite table with the series' exact values and slopes; between
            # nodes the table matches the series to ~1e-13 rad (tests/test_paths.py measures it)
            # at a fraction of the cost of summing every harmonic for one float.  On the
            # evenly spaced nodes the series is an inverse FFT.
            size, w = self._size, 2.0 * math.pi / self.length
            s = np.arange(size + 1) * self._h
            if self.k.size and self.k[-1] < size // 2:
                spectrum = np.zeros((2, size // 2 + 1), dtype=complex)
                spectrum[0, self.k.astype(np.int64)] = 0.5 * size * self._c
                spectrum[1, self.k.astype(np.int64)] = 0.5 * size * self._c * (1j * w * self.k)
                periodic = np.fft.irfft(spectrum, size)
                periodic = np.concatenate([periodic, periodic[:, :1]], axis=1)
            else:
                arg = np.multiply.outer(s * (1j * w), self.k)
                periodic = np.array([(np.exp(arg) @ self._c).real, (np.exp(arg) @ (1j * w * self.k * self._c)).real])
            value = self.period / self.length * s + self.a0 + periodic[0]
            slope = self.period / self.length + periodic[1]
            self._table = (value, slope * self._h)
        return self._table

    @property
    def intervals(self) -> np.ndarray:
        """(4, size) array: row by row v_i, m_i, v_(i+1), m_(i+1) of :attr:`table` for the interval i.

        The same numbers as the table, laid out so that an array look-up gathers every
        interval's four coefficients with one ``take`` instead of four fancy indexings and
        an ``i + 1``.
        """
        if self._intervals is None:
            value, slope = self.table
            self._intervals = np.array([value[:-1], slope[:-1], value[1:], slope[1:]])
        return self._intervals

    def _build_lists(self) -> None:
        value, slope = self.table
        self._value_list, self._slope_list = value.tolist(), slope.tolist()

    def at(self, s, xp=NUMPY):
        """The parameter t(s) at wrapped arc length s in [0, L] (also ``self(s, xp)``).

        The series on CasADi symbols, the Hermite table on floats and NumPy arrays.
        """
        if xp.name == "math":  # first: the single env's look-up at every step
            if self._value_list is None:
                self._build_lists()
            values, slopes, take = self._value_list, self._slope_list, xp.take
            u = s / self._h
            i = xp.minimum(xp.index(u), self._size - 1)  # s = L exactly, or round-off above it: the last interval
            tau = u - i
            v0, v1 = take(values, i), take(values, i + 1)  # (namespace operations: omr_gym.kernel traces them)
            m0, m1 = take(slopes, i), take(slopes, i + 1)
        elif xp.name == "casadi":
            return self.series(s, xp)
        else:
            h, last = self._array_steps  # 0-d arrays: a ufunc converts a Python number operand at every call
            u = s / h  # float64 for any real s (h is a float64 array)
            i = np.minimum(u.astype(np.int64), last)
            tau = u - i
            v0, m0, v1, m1 = xp.take(self.intervals, i)  # one gather, any shape of s
        tau2 = tau * tau
        tau3 = tau2 * tau
        cubic, square = 2.0 * tau3, 3.0 * tau2  # each shared by two of the basis functions (the same floats)
        return v0 * (cubic - square + 1.0) + m0 * (tau3 - 2.0 * tau2 + tau) + v1 * (square - cubic) + m1 * (tau3 - tau2)

    __call__ = at


# --------------------------------------------------------------------------------------
# Paths
# --------------------------------------------------------------------------------------


class Path(ABC):
    """An arc-length-parameterised planar path.

    Attributes:
        length: total arc length in m.
        closed: True for a loop (s wraps modulo ``length`` for look-ups), False for an
            open path (the episode ends at s = length).
        orientation: the desired orientation profile theta_d(s).
        supports_sx: whether :meth:`frame` accepts CasADi SX symbols (else MX only).
    """

    closed: bool = True
    supports_sx: bool = True
    name: str = "path"

    def __init__(self, orientation=None) -> None:
        self.orientation = _as_orientation(orientation)

    @property
    @abstractmethod
    def length(self) -> float:
        """Arc length of the whole path, m."""

    @abstractmethod
    def curve(self, t, xp=NUMPY):
        """The curve c(t) and its first two derivatives at the path's own parameter t.

        This is what a new path implements (with :attr:`length` and :meth:`parameter`);
        :meth:`frame` derives the tangent angle phi_d and the curvature kappa from it.  It
        must use only ``xp`` operations (``xp.sin``, ``xp.sqrt``, ``xp.where``, arithmetic:
        :mod:`omr_gym.backend`), so that one body runs on floats (``MATH``), NumPy arrays
        (``NUMPY``) and CasADi symbols (``casadi_ops()``, the MPC's prediction model).

        Args:
            t: The curve parameter (unitless or in the curve's own unit), a float, an
                array of any shape or a CasADi expression.
            xp: The array namespace of ``t``.

        Returns:
            ``(x, y, dx/dt, dy/dt, d2x/dt2, d2y/dt2)``, each of the type and shape of ``t``:
            the position in m and its first and second derivatives in t (m per unit of t
            and m per unit of t squared).
        """

    @abstractmethod
    def parameter(self, s, xp=NUMPY):
        """The curve parameter t at (wrapped) arc length s."""

    def wrap(self, s, xp=NUMPY):
        """Arc length used for look-ups: modulo the length on a loop, clamped on an open path."""
        length = self.length  # a property: looked up once
        if self.closed:
            return s - length * xp.floor(s / length)
        return xp.minimum(xp.maximum(s, 0.0), length)

    def frame(self, s, xp=NUMPY) -> PathFrame:
        """The reference frame at arc length s (any shape; NumPy or CasADi)."""
        sw = self.wrap(s, xp)
        x, y, dx, dy, ddx, ddy = self.curve(self.parameter(sw, xp), xp)
        phi = xp.arctan2(dy, dx)
        speed_sq = dx * dx + dy * dy
        kappa = (dx * ddy - dy * ddx) / (speed_sq * xp.sqrt(speed_sq))
        theta_d, dtheta_d = self.orientation(sw, phi, kappa, xp)
        return new_named(PathFrame, (x, y, phi, kappa, theta_d, dtheta_d))

    def position(self, s) -> np.ndarray:
        """Points (..., 2) on the path at arc lengths s, in m."""
        f = self.frame(np.asarray(s, dtype=float))
        return np.stack([f.x, f.y], axis=-1)

    def sample(self, n: int = 500) -> np.ndarray:
        """The path at ``n`` points (n, 2), evenly spaced in arc length, for drawing."""
        end = self.length * (1.0 - 1.0 / n) if self.closed else self.length
        return self.position(np.linspace(0.0, end, n))

    def project(self, x: float, y: float, samples: int = 2000) -> float:
        """Arc length of the point on the path closest to (x, y), in m."""
        s_grid = np.linspace(0.0, self.length, samples, endpoint=not self.closed)
        pts = self.position(s_grid)
        s = float(s_grid[np.argmin(np.sum((pts - [x, y]) ** 2, axis=1))])
        for _ in range(8):
            f = self.frame(np.array(s))
            ds = (x - float(f.x)) * math.cos(float(f.phi)) + (y - float(f.y)) * math.sin(float(f.phi))
            s += ds
            if not self.closed:
                s = min(max(s, 0.0), self.length)
            if abs(ds) < 1e-13:
                break
        return s % self.length if self.closed else s

    @property
    def max_curvature(self) -> float:
        """Largest |kappa| in 1/m, from 20001 samples evenly spaced in arc length."""
        return _sampled_max_curvature(self)

    def __repr__(self) -> str:
        return f"{type(self).__name__}(length={self.length:.4f}, orientation={self.orientation!r})"


def _parabola_peak(t, h, below, mid, above):
    """Abscissae and values of the peaks of the parabolas through three points.

    The points are (t - h, below), (t, mid), (t + h, above); the middle points themselves
    are returned where the three are not concave.
    """
    bend = below - 2.0 * mid + above
    concave = bend < 0.0
    bend = np.where(concave, bend, -1.0)
    step = np.where(concave, np.clip(0.5 * (below - above) / bend, -1.0, 1.0), 0.0)
    return t + step * h, mid - 0.125 * np.where(concave, (above - below) ** 2 / bend, 0.0)


def _sampled_max_curvature(path: Path, samples: int = 20001) -> float:
    """Largest |kappa| in 1/m over ``samples`` arc lengths evenly spaced on [0, L]."""
    return float(np.max(np.abs(path.frame(np.linspace(0.0, path.length, samples)).kappa)))


class _ClosedAnalyticPath(Path):
    """A closed curve with period ``period`` in t and an analytic speed |c'(t)|.

    t(s) (:class:`_FourierMap`) is built on first use, or by :meth:`_build_map`.
    """

    period = 2.0 * math.pi

    def _speed(self, t: np.ndarray) -> np.ndarray:
        _, _, dx, dy, _, _ = self.curve(t)
        return np.hypot(dx, dy)

    @functools.cached_property
    def _map(self) -> _FourierMap:
        fourier = _FourierMap(self._speed, self.period)
        # The map's own method and length stand in for the two below from now on: a look-up
        # in the instance, not a Python call, at every frame of the single env.
        self.__dict__["parameter"] = fourier.at
        self.__dict__["length"] = fourier.length
        return fourier

    def _build_map(self) -> None:
        _ = self._map

    @functools.cached_property
    def length(self) -> float:  # replaced by a plain value once the map exists
        return self._map.length

    def parameter(self, s, xp=NUMPY):
        return self._map.at(s, xp)

    def _abs_curvature(self, t: np.ndarray) -> np.ndarray:
        _, _, dx, dy, ddx, ddy = self.curve(t)
        speed_sq = dx * dx + dy * dy
        return np.abs(dx * ddy - dy * ddx) / (speed_sq * np.sqrt(speed_sq))

    @functools.cached_property
    def _peak_curvature(self) -> float:
        # The analytic curvature as a function of t needs no arc length: sample it over a
        # period, then refine every local maximum near the largest by parabolic
        # interpolation, on the samples' own brackets and then on two narrower ones.
        h = self.period / _CURVATURE_SAMPLES
        kappa = self._abs_curvature(np.arange(_CURVATURE_SAMPLES) * h)
        ring = np.concatenate([kappa[-1:], kappa, kappa[:1]])
        below, mid, above = ring[:-2], ring[1:-1], ring[2:]
        local = np.nonzero((mid >= below) & (mid >= above) & (mid >= 0.98 * np.max(kappa)))[0]
        t, below, mid, above = local * h, below[local], mid[local], above[local]
        for narrower in (1e-3, 1e-5):
            t, _ = _parabola_peak(t, h, below, mid, above)
            h = narrower
            below, mid, above = self._abs_curvature(np.concatenate([t - h, t, t + h])).reshape(3, -1)
        _, peak = _parabola_peak(t, h, below, mid, above)
        return float(np.max(np.maximum(peak, mid)))

    @property
    def max_curvature(self) -> float:
        """Largest |kappa| in 1/m, the maximum of the analytic curvature over the parameter.

        From a dense sample in t, each peak refined to ~1e-12 relative.
        """
        return self._peak_curvature


class FigureEight(_ClosedAnalyticPath):
    """The paper's path (Eq. 14): x = a sin t, y = b sin 2t, a = 1.8 m, b = 1.2 m.

    Length 12.8596 m; it starts at the origin heading up and to the right.  a and b are path
    sizes (1e-3 to 1e6 m) with a / b in [0.4, 20]: beyond, the speed |c'(t)| varies so much
    over the curve that the table of t(s) parts from its Fourier series by more than 2e-10 rad
    (1e-13 at the paper's 1.5) and, further out, the series itself is not resolved within
    65536 nodes (docs/environment.md, "Ranges").
    """

    name = "eight"

    def __init__(self, a: float = 1.8, b: float = 1.2, orientation=None) -> None:
        super().__init__(orientation)
        self.a, self.b = in_range("FigureEight a", a, "path size"), in_range("FigureEight b", b, "path size")
        in_range("FigureEight a / b", self.a / self.b, "eight a / b")
        self._build_map()

    def curve(self, t, xp=NUMPY):
        """Position (Eq. 14) and its first two derivatives in t."""
        a, b = self.a, self.b
        t2 = 2.0 * t
        st, ct, s2, c2 = xp.sin(t), xp.cos(t), xp.sin(t2), xp.cos(t2)
        return a * st, b * s2, a * ct, 2.0 * b * c2, -a * st, -4.0 * b * s2


class Circle(Path):
    """A circle of ``radius`` m about ``center``, counter-clockwise from (cx + r, cy).

    ``radius`` is a path size (1e-3 to 1e6 m), ``center`` a point within +-1e6 m.
    """

    name = "circle"

    def __init__(self, radius: float = 1.0, center=(0.0, 0.0), orientation=None) -> None:
        super().__init__(orientation)
        self.radius = in_range("Circle radius", radius, "path size")
        self.center = _point("Circle center", center)

    @property
    def length(self) -> float:
        """2 pi R, m."""
        return 2.0 * math.pi * self.radius

    def parameter(self, s, xp=NUMPY):
        """The parameter t = s / R."""
        return s / self.radius

    def curve(self, t, xp=NUMPY):
        """Position and its first two derivatives in t."""
        r, (cx, cy) = self.radius, self.center
        ct, st = xp.cos(t), xp.sin(t)
        return cx + r * ct, cy + r * st, -r * st, r * ct, -r * ct, -r * st


class Line(Path):
    """A straight open path of ``length`` m from ``start`` with heading ``heading`` rad.

    ``length`` is a path size (1e-3 to 1e6 m), ``start`` a point within +-1e6 m, ``heading``
    within +-1e6 rad.
    """

    name = "line"
    closed = False

    def __init__(self, length: float = 10.0, start=(0.0, 0.0), heading: float = 0.0, orientation=None):
        super().__init__(orientation)
        self._length = in_range("Line length", length, "path size")
        self.start = _point("Line start", start)
        self.heading = in_range("Line heading", heading, "path angle")

    @property
    def length(self) -> float:
        """The segment length, m."""
        return self._length

    def parameter(self, s, xp=NUMPY):
        """The parameter t = s."""
        return s

    def curve(self, t, xp=NUMPY):
        """Position and its first two derivatives in t."""
        c, s = math.cos(self.heading), math.sin(self.heading)
        zero = 0.0 * t
        return self.start[0] + c * t, self.start[1] + s * t, zero + c, zero + s, zero, zero


class StarCurve(_ClosedAnalyticPath):
    """A smooth closed star-shaped curve r(t) = R (1 + sum_k a_k cos kt + b_k sin kt).

    With sum_k |a_k| + |b_k| < 1 the radius stays positive, so the curve is simple and its
    speed sqrt(r^2 + r'^2) never vanishes.  t(s) is built on first use (``length``, ``frame``),
    and :attr:`max_curvature` needs none of it, so a rejected random draw costs little.
    ``radius`` is a path size (1e-3 to 1e6 m), ``center`` a point within +-1e6 m.
    """

    name = "random"

    def __init__(self, radius: float, cos_coeffs, sin_coeffs, center=(0.0, 0.0), orientation=None):
        super().__init__(orientation)
        self.a = real_array("StarCurve cos_coeffs", cos_coeffs).ravel()
        self.b = real_array("StarCurve sin_coeffs", sin_coeffs).ravel()
        if self.a.shape != self.b.shape:
            raise ValueError("StarCurve cos_coeffs and sin_coeffs must have the same length")
        self.radius = in_range("StarCurve radius", radius, "path size")
        if np.sum(np.abs(self.a)) + np.sum(np.abs(self.b)) >= 1.0:
            raise ValueError("StarCurve needs sum |a_k| + |b_k| < 1 so that the radius stays positive")
        self.center = _point("StarCurve center", center)
        self._k = np.arange(2, 2 + self.a.size, dtype=float)
        self._weights = self._power_weights()

    def _power_weights(self) -> np.ndarray:
        """W with (x, x', x'', y, y', y'') = Re(W @ (e^{ijt}; j = 1..J)) for NumPy evaluation.

        x + i y = R e^{it} (1 + sum_k Re((a_k - i b_k) e^{ikt})) is the trigonometric
        polynomial sum_m g_m e^{imt} over m = 1, 1 + k, 1 - k (never 0, as k >= 2); its d-th
        derivative has the coefficients h = g (i m)^d, and e^{imt} = conj(e^{i|m|t}) for m < 0.
        """
        k = self._k.astype(np.int64)
        m = np.concatenate([[1], 1 + k, 1 - k])
        g = self.radius * np.concatenate([[1.0], 0.5 * (self.a - 1j * self.b), 0.5 * (self.a + 1j * self.b)])
        h = g[:, None] * (1j * m[:, None]) ** np.arange(3)
        positive = (m > 0)[:, None]
        x = np.where(positive, h, h.conj())  # x = Re(sum x_j e^{ijt})
        y = np.where(positive, -1j * h, 1j * h.conj())  # y = Im(...) = Re(-i ...)
        weights = np.zeros((int(np.max(np.abs(m))), 6), dtype=complex)
        np.add.at(weights, np.abs(m) - 1, np.concatenate([x, y], axis=1))
        return weights.T

    def _radius(self, t, xp):
        r, dr, ddr = 1.0 + 0.0 * t, 0.0 * t, 0.0 * t
        for k, a, b in zip(self._k, self.a, self.b, strict=True):
            c, s = xp.cos(k * t), xp.sin(k * t)
            r = r + a * c + b * s
            dr = dr + k * (-a * s + b * c)
            ddr = ddr - k * k * (a * c + b * s)
        return self.radius * r, self.radius * dr, self.radius * ddr

    def curve(self, t, xp=NUMPY):
        """Position and its first two derivatives in t (r(t) times the unit circle)."""
        if xp.name == "numpy" and np.ndim(t) > 0:
            # e^{ijt} by running products (one trigonometric pair in all), then one small
            # matrix product gives the curve and both derivatives
            t = np.asarray(t, dtype=float)
            powers = np.empty((self._weights.shape[1], t.size), dtype=complex)
            powers[0] = np.cos(t).ravel() + 1j * np.sin(t).ravel()
            for j in range(1, powers.shape[0]):
                np.multiply(powers[j - 1], powers[0], out=powers[j])
            x, dx, ddx, y, dy, ddy = (self._weights @ powers).real.reshape((6, *t.shape))
            return self.center[0] + x, self.center[1] + y, dx, dy, ddx, ddy
        r, dr, ddr = self._radius(t, xp)
        c, s = xp.cos(t), xp.sin(t)
        x, y = self.center[0] + r * c, self.center[1] + r * s
        dx, dy = dr * c - r * s, dr * s + r * c
        ddx = ddr * c - 2.0 * dr * s - r * c
        ddy = ddr * s + 2.0 * dr * c - r * s
        return x, y, dx, dy, ddx, ddy


def _radius_range(value: Any) -> tuple[float, float]:
    """(low, high) of random_closed_curve's radius range: two path sizes in m, low <= high."""
    try:
        low, high = value
    except (TypeError, ValueError):
        raise ValueError(f"radius_range must be two path sizes (low, high) in m, got {value!r}") from None
    low, high = in_range("radius_range low", low, "path size"), in_range("radius_range high", high, "path size")
    if low > high:
        raise ValueError(f"radius_range must have low <= high, got {value!r}")
    return low, high


def random_closed_curve(
    rng: np.random.Generator | int | None = None,
    radius_range: tuple[float, float] = (1.0, 1.6),
    harmonics: int = 3,
    roughness: float = 0.22,
    max_curvature: float = 3.5,
    orientation=None,
) -> StarCurve:
    """A seeded random smooth closed curve for training diversity.

    Harmonics 2..harmonics+1 with amplitudes drawn uniformly and rescaled so that their sum
    is ``roughness`` * U(0.3, 1); curves whose curvature exceeds ``max_curvature`` 1/m are
    redrawn, so the family stays in the range of the paper's figure eight (|kappa| <= 3.3).
    With the defaults no draw is ever redrawn (max |kappa| <= 2.13 1/m over seeds 0-1999,
    docs/paths.md) and a curve costs well under a millisecond.

    Args:
        rng: a Generator or a seed; each attempt takes 8 doubles from it (the radius, the
            2 x ``harmonics`` amplitudes and their scale).
        radius_range: (low, high) of the uniform mean radius R in m, both path sizes
            (1e-3 to 1e6 m).
        harmonics: number of harmonics (1, 2, ...).
        roughness: the largest sum of |amplitudes| (relative to R), in [0, 1).
        max_curvature: the curvature bound in 1/m.  The analytic peak decides; within
            1e-5 relative above the bound, the 20001-sample estimate in arc length of
            earlier versions decides, so that a seed draws the same curve as before.
        orientation: the desired orientation profile (see :meth:`omr_gym.path_spec.PathSpec.build`).

    Returns:
        The :class:`StarCurve`, with its t(s) series built.

    Raises:
        ValueError: a parameter out of its range, or ``max_curvature`` too small for the other
            parameters (100 draws in a row exceeded it).
    """
    low, high = _radius_range(radius_range)
    harmonics = positive_int("harmonics", harmonics)
    roughness = in_range("roughness", roughness, "random-curve roughness")
    max_curvature = positive_float("max_curvature", max_curvature)
    rng = np.random.default_rng(rng)
    for _ in range(100):
        radius = rng.uniform(low, high)
        amps = rng.uniform(-1.0, 1.0, size=(2, harmonics)) / np.arange(2, 2 + harmonics)
        amps *= roughness * rng.uniform(0.3, 1.0) / np.sum(np.abs(amps))
        curve = StarCurve(radius, amps[0], amps[1], orientation=orientation)
        peak = curve.max_curvature
        if max_curvature < peak <= max_curvature * (1.0 + _BOUND_MARGIN):
            # Just above the bound, decide on the 20001-sample estimate in arc length that
            # earlier versions used (it is low by up to ~1e-7 relative), so that every seed
            # keeps drawing the same curve.
            peak = _sampled_max_curvature(curve)
        if peak <= max_curvature:
            curve._build_map()
            return curve
    raise ValueError(
        f"max_curvature={max_curvature!r} 1/m is too small for radius_range=({low!r}, {high!r}) m and "
        f"roughness={roughness!r}: 100 draws in a row exceeded it; raise max_curvature or the radii"
    )


class WaypointPath(Path):
    """A path through user waypoints (an N x 2 array in m, each coordinate within +-1e6), smoothed by a cubic spline.

    ``smoothing`` is FITPACK's smoothing factor in m^2 (0 interpolates the points, at most
    1e12).  With ``closed=True`` the spline is periodic.  The curve and t(s) are B-splines,
    which CasADi evaluates in MX graphs only (``supports_sx`` is False).  Booleans and complex
    numbers are refused as coordinates (docs/environment.md, "Ranges").
    """

    name = "waypoints"
    supports_sx = False

    def __init__(self, waypoints, smoothing: float = 0.0, closed: bool = False, orientation=None):
        super().__init__(orientation)
        from scipy.interpolate import BSpline, make_interp_spline, splprep  # SciPy: only waypoint paths need it

        pts = waypoint_array(waypoints)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"waypoints must be an N x 2 array, got shape {pts.shape}")
        keep = np.concatenate([[True], np.any(np.diff(pts, axis=0) != 0.0, axis=1)])
        pts = pts[keep]
        if closed and np.allclose(pts[0], pts[-1]):
            pts = pts[:-1]
        if len(pts) < 4:
            raise ValueError(f"waypoints need at least 4 distinct points, got {len(pts)}")
        _check_polyline(pts)
        smoothing = in_range("smoothing", smoothing, "waypoint smoothing")
        self.closed = boolean("closed", closed)
        if self.closed:
            pts = np.vstack([pts, pts[:1]])
        try:
            tck, _ = splprep(pts.T, s=smoothing, k=3, per=int(self.closed))
        except ValueError as exc:  # FITPACK's "Invalid inputs.": chord parameters that round to equal
            raise ValueError(
                f"waypoints: FITPACK cannot fit a spline through them ({str(exc).strip() or 'invalid inputs'}); "
                "drop points that nearly coincide with their neighbours"
            ) from None
        knots, coeffs, k = tck
        n = len(knots) - k - 1
        self._xy = BSpline(knots, np.stack([c[:n] for c in coeffs], axis=-1), k)
        self._dxy = self._xy.derivative(1)
        self._ddxy = self._xy.derivative(2)
        self._t0, self._t1 = float(knots[k]), float(knots[n])

        def speed(t):
            return np.linalg.norm(self._dxy(t), axis=-1)

        edges = np.linspace(self._t0, self._t1, 4097)
        if np.min(speed(np.linspace(self._t0, self._t1, 20001))) < 1e-9:
            raise ValueError("the waypoint spline has a cusp (zero speed); increase smoothing")
        cumulative = _cumulative_arc_length(speed, edges)
        self._length = float(cumulative[-1])
        s_grid = np.linspace(0.0, self._length, 2001)
        t_grid = _invert_arc_length(speed, edges, cumulative, s_grid) - self._t0
        self._t_of_s = make_interp_spline(s_grid, t_grid, k=3)
        self.waypoints = pts
        self._casadi = None

    @property
    def length(self) -> float:
        """Arc length of the spline, m."""
        return self._length

    def _casadi_splines(self):
        if self._casadi is None:
            import casadi as ca  # CasADi: only the MPC's symbolic paths need it

            def to_ca(name, spl, m):
                n = len(spl.t) - spl.k - 1
                coeffs = np.asarray(spl.c[:n]).reshape(n, m).ravel().tolist()
                return ca.Function.bspline(name, [spl.t.tolist()], coeffs, [spl.k], m, {})

            self._casadi = (
                to_ca("t_of_s", self._t_of_s, 1),
                to_ca("xy", self._xy, 2),
                to_ca("dxy", self._dxy, 2),
                to_ca("ddxy", self._ddxy, 2),
            )
        return self._casadi

    def parameter(self, s, xp=NUMPY):
        """t(s) from the arc-length B-spline."""
        if xp.name == "casadi":
            return self._t0 + self._casadi_splines()[0](s)
        t = self._t0 + self._t_of_s(s)
        return float(t) if xp.name == "math" else t

    def curve(self, t, xp=NUMPY):
        """Position and its first two derivatives from the smoothing spline."""
        if xp.name != "casadi":
            t = np.clip(t, self._t0, self._t1)
            xy, d, dd = self._xy(t), self._dxy(t), self._ddxy(t)
            out = (xy[..., 0], xy[..., 1], d[..., 0], d[..., 1], dd[..., 0], dd[..., 1])
            return tuple(float(v) for v in out) if xp.name == "math" else out
        _, xy, d, dd = self._casadi_splines()
        # CasADi's degree-1 B-spline is off exactly at the first knot of a periodic knot
        # vector; nudging t by 1e-12 of the domain changes kappa by far less than rounding.
        nudge = 1e-12 * (self._t1 - self._t0)
        a, b, c = xy(t), d(t), dd(xp.minimum(xp.maximum(t, self._t0 + nudge), self._t1 - nudge))
        return a[0], a[1], b[0], b[1], c[0], c[1]

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_casadi"] = None
        return state


def waypoint_array(waypoints: Any) -> np.ndarray:
    """Waypoints as a float array (m): real numbers, no booleans, each within +-1e6 m.

    The one check of waypoint coordinates: :class:`WaypointPath` and the path grammar
    (:func:`omr_gym.path_spec.parse_path_spec`) call it.  The shape is the caller's to check.

    Raises:
        ValueError: One line: booleans, complex numbers, non-numbers, NaN, inf, or a
            coordinate outside +-1e6 m.
    """
    message = "waypoints must be an N x 2 array of numbers (x, y in m: finite and real, no booleans)"
    return coordinates("waypoints", waypoints, "path coordinate", message)


def _check_polyline(pts: np.ndarray) -> None:
    """Refuse waypoints whose polyline is shorter than the smallest path size (1e-3 m).

    Such a spline's curvature (1 / its size) would go beyond the circle's and the eight's at
    their smallest, and below 1e-9 m the spline's speed test cannot tell it from a cusp.
    """
    low = RANGES["path size"].low
    length = float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
    if not length >= low:
        raise ValueError(
            f"waypoints must span a polyline of at least {low:g} m (a path size, {RANGES['path size']}), "
            f"got {length!r} m"
        )


def _point(name: str, value: Any) -> tuple[float, float]:
    """(x, y) in m from two real numbers within +-1e6 m (a centre, a start)."""
    message = f"{name} must be two finite real numbers (x, y in m), got {value!r}"
    p = coordinates(name, value, "path coordinate", message)
    if p.shape != (2,):
        raise ValueError(f"{name} must be two numbers (x, y in m), got shape {p.shape}")
    return float(p[0]), float(p[1])
