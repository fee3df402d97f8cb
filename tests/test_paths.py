"""Arc-length paths: the paper's eight, the other shapes, theta_d profiles, CasADi agreement."""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from omr_gym.backend import MATH, casadi_ops
from omr_gym.paths import (
    Circle,
    FigureEight,
    FunctionOrientation,
    Line,
    StarCurve,
    TangentOrientation,
    WaypointPath,
    make_path,
    random_closed_curve,
)

WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6], [4.0, 0.0], [5.0, 0.5]])


def all_paths():
    return [
        FigureEight(),
        Circle(0.8, center=(0.5, -0.2)),
        Line(5.0, start=(1.0, 2.0), heading=0.7),
        random_closed_curve(3),
        WaypointPath(WAYPOINTS),
        WaypointPath(np.array([[1, 0], [0, 1], [-1, 0], [0, -1.2]]) * 1.5, closed=True),
    ]


@pytest.fixture(params=range(6), ids=["eight", "circle", "line", "random", "waypoints", "waypoints-closed"])
def path(request):
    return all_paths()[request.param]


def test_paper_eight_length_and_curvature():
    eight = FigureEight()
    assert eight.length == pytest.approx(12.8596, abs=5e-5)
    assert eight.max_curvature == pytest.approx(3.28, abs=0.01)
    f = eight.frame(np.array(0.0))
    assert_allclose([f.x, f.y], [0.0, 0.0], atol=1e-12)
    assert float(f.phi) == pytest.approx(math.atan2(2.4, 1.8), abs=1e-12)
    assert float(f.theta_d) == pytest.approx(1.5 * math.pi)
    assert float(f.dtheta_d) == 0.0


def test_eight_matches_the_parametric_curve():
    eight = FigureEight()
    t = np.linspace(0.0, 2.0 * np.pi, 101)
    s = np.array([eight.project(1.8 * np.sin(ti), 1.2 * np.sin(2 * ti)) for ti in t[:-1]])
    pts = eight.position(s)
    assert_allclose(pts, np.stack([1.8 * np.sin(t[:-1]), 1.2 * np.sin(2 * t[:-1])], axis=-1), atol=1e-9)


def test_arc_length_parameterisation_has_unit_speed(path):
    s = np.linspace(0.01, path.length - 0.01, 4001)
    pts = path.position(s)
    ds = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    # chord over arc: 1 - kappa^2 h^2 / 24 for a small step h
    assert_allclose(ds / np.diff(s), 1.0, atol=1e-5)


def test_tangent_and_curvature_are_consistent(path):
    s = np.linspace(0.05, path.length - 0.05, 500)
    h = 1e-5
    f, fp, fm = path.frame(s), path.frame(s + h), path.frame(s - h)
    heading = np.arctan2(fp.y - fm.y, fp.x - fm.x)
    assert_allclose(np.angle(np.exp(1j * (heading - f.phi))), 0.0, atol=1e-7)
    dphi = np.angle(np.exp(1j * (fp.phi - fm.phi))) / (2 * h)
    assert_allclose(f.kappa, dphi, atol=2e-5 * max(1.0, np.max(np.abs(f.kappa))))


def test_closed_paths_wrap_and_open_paths_clamp(path):
    a, b = path.frame(np.array(0.3)), path.frame(np.array(0.3 + path.length))
    if path.closed:
        assert_allclose([a.x, a.y, a.phi], [b.x, b.y, b.phi], atol=1e-9)
        assert_allclose(path.position(0.0), path.position(path.length - 1e-12), atol=1e-9)
    else:
        end = path.frame(np.array(path.length))
        assert_allclose([b.x, b.y], [end.x, end.y], atol=1e-12)
        start = path.frame(np.array(-1.0))
        assert_allclose(path.position(0.0), [start.x, start.y], atol=1e-12)


def test_float_array_and_casadi_evaluations_agree(path):
    """One source of truth: the simulator's floats, the batched env's arrays and the MPC's
    CasADi graph evaluate the same function."""
    s = np.linspace(0.0, 1.5 * path.length, 37)
    arr = path.frame(s)
    xp = casadi_ops()
    sym = ca.SX.sym("s") if path.supports_sx else ca.MX.sym("s")
    fn = ca.Function("frame", [sym], list(path.frame(sym, xp)))
    for i, si in enumerate(s):
        scalar = path.frame(float(si), MATH)
        sym_val = [float(v) for v in fn(si)]
        for name, a, b, c in zip(arr._fields, arr, scalar, sym_val, strict=True):
            assert float(a[i]) == pytest.approx(b, abs=1e-11), name
            # the table (floats, arrays) against the series (CasADi): ~1e-13 rad in t
            assert c == pytest.approx(b, abs=1e-9), name


def test_fourier_table_matches_the_series():
    for p in (FigureEight(), random_closed_curve(11)):
        s = np.random.default_rng(1).uniform(0.0, p.length, 20000)
        assert np.max(np.abs(p._map(s) - p._map.series(s))) < 1e-12


def test_circle_and_line_geometry():
    c = Circle(2.0)
    assert c.length == pytest.approx(4 * math.pi)
    assert_allclose(c.frame(np.linspace(0, 10, 7)).kappa, 0.5)
    line = Line(3.0, heading=0.5)
    assert not line.closed
    assert_allclose(line.frame(np.array([0.0, 1.0])).phi, 0.5)
    assert_allclose(line.frame(np.array([2.0])).kappa, 0.0)


def test_random_curves_are_seeded_smooth_and_bounded():
    a, b, c = random_closed_curve(5), random_closed_curve(5), random_closed_curve(6)
    assert a.length == b.length and a.length != c.length
    for seed in range(8):
        curve = random_closed_curve(seed)
        assert isinstance(curve, StarCurve) and curve.closed
        assert curve.max_curvature <= 3.5
        assert 4.0 < curve.length < 14.0


def test_waypoint_path_interpolates_its_points():
    p = WaypointPath(WAYPOINTS)
    s = np.array([p.project(x, y) for x, y in WAYPOINTS])
    assert_allclose(p.position(s), WAYPOINTS, atol=1e-7)
    assert np.all(np.diff(s) > 0)
    assert not p.supports_sx


def test_orientation_profiles():
    tangent = FigureEight(orientation=TangentOrientation(0.3))
    f = tangent.frame(np.linspace(0, 5, 11))
    assert_allclose(f.theta_d, f.phi + 0.3)
    assert_allclose(f.dtheta_d, f.kappa)
    wave = Circle(1.0, orientation=FunctionOrientation(lambda s: 0.2 * np.sin(s), lambda s: 0.2 * np.cos(s)))
    f = wave.frame(np.array([1.0]))
    assert_allclose([f.theta_d[0], f.dtheta_d[0]], [0.2 * math.sin(1.0), 0.2 * math.cos(1.0)])
    assert float(FigureEight(orientation=1.0).frame(np.array(2.0)).theta_d) == 1.0


def test_projection_finds_the_nearest_point():
    eight = FigureEight()
    s_true = 4.321
    f = eight.frame(np.array(s_true))
    x, y = float(f.x) - 0.05 * math.sin(float(f.phi)), float(f.y) + 0.05 * math.cos(float(f.phi))
    assert eight.project(x, y) == pytest.approx(s_true, abs=1e-9)


@pytest.mark.parametrize(
    "factory, match",
    [
        (lambda: make_path("spiral"), "valid names: eight, circle, line, random"),
        (lambda: Circle(-1.0), "radius"),
        (lambda: Line(0.0), "length"),
        (lambda: WaypointPath(np.zeros((5, 3))), "N x 2"),
        (lambda: WaypointPath([[0, 0], [1, 1], [2, 0]]), "at least 4"),
        (lambda: WaypointPath([[0, 0], [1, np.nan], [2, 0], [3, 1]]), "finite"),
        (lambda: StarCurve(1.0, [0.6], [0.5]), "radius stays positive"),
        (lambda: FigureEight(orientation=lambda s: s), "derivative"),
        (lambda: FigureEight(orientation="sideways"), "orientation must be"),
        (lambda: FigureEight(a=-1.0), "positive"),
    ],
)
def test_bad_paths(factory, match):
    with pytest.raises(ValueError, match=match):
        factory()
