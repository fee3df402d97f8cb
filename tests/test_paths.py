"""Arc-length paths: the paper's eight, the other shapes, theta_d profiles, CasADi agreement."""

import math

import casadi as ca
import numpy as np
import pytest
from numpy.testing import assert_allclose

from omr_gym.backend import MATH, casadi_ops
from omr_gym.path_spec import make_path
from omr_gym.paths import (
    Circle,
    FigureEight,
    FunctionOrientation,
    Line,
    StarCurve,
    TangentOrientation,
    WaypointPath,
    _sampled_max_curvature,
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


# Frames of random_closed_curve(seed) computed by the original implementation (panel
# quadrature, Newton inversion and a 2048-sample FFT of t(s)): the fast construction must
# reproduce the same curves.  Rows: s = 0, 0.7, 2.5 m and 0.61 L; columns x, y, phi, kappa.
RANDOM_REFERENCE = {
    3: dict(
        length=6.625629137981098,
        radius=1.0513895002861746,
        terms=31,
        next_draw=0.7345771514092145,
        frames=[
            [1.0492933057923461, -4.3890931902666885e-13, 1.663317398854174, 1.0819011473876494],
            [0.7651057275947835, 0.6278299267966955, 2.2713937750677253, 0.6406559686874208],
            [-0.7861750000980666, 0.7648976383159795, -2.250021089688744, 1.0673306534095155],
            [-0.7649385770788271, -0.6731375220829792, -0.9304869973508326, 0.8832471220075362],
        ],
        t=[-4.1829040231533554e-13, 0.6871639432620187, 2.3699114669183596, 3.863241296726791],
    ),
    11: dict(
        length=6.7947398416389255,
        radius=1.0771421216615198,
        terms=41,
        next_draw=0.9483284532917751,
        frames=[
            [1.0636294290411432, -9.145437233878482e-14, 1.623975831317368, 0.7184201729395844],
            [0.8523623745043005, 0.6580169777771099, 2.1901337872915008, 1.092539674983662],
            [-0.7865373956879246, 0.8271003350719064, -2.486235285253584, 1.3011435817998405],
            [-0.7967098766042519, -0.6759581215309524, -0.9905872856059323, 0.9057714305054198],
        ],
        t=[-8.598330381026642e-14, 0.6574280956500774, 2.331062208036885, 3.8451786039275966],
    ),
    2024: dict(
        length=8.856792514292906,
        radius=1.4054988027887692,
        terms=36,
        next_draw=0.35964689168935093,
        frames=[
            [1.3824875981964087, -3.873147412318534e-14, 1.6066358205791698, 0.7288116332788006],
            [1.2105437101699172, 0.6739456989832344, 2.003538944891048, 0.48883847047819917],
            [-0.23699023991488444, 1.406938800427313, -2.802607590039012, 0.7749021890163674],
            [-1.1095839983380449, -0.9135434788157247, -0.9203516132054302, 0.6786243440242009],
        ],
        t=[-2.8015784137025435e-14, 0.5079953200718355, 1.7376736913577189, 3.830392665142986],
    ),
}


@pytest.mark.parametrize("seed", sorted(RANDOM_REFERENCE))
def test_random_curve_matches_the_original_construction(seed):
    ref = RANDOM_REFERENCE[seed]
    rng = np.random.default_rng(seed)
    curve = random_closed_curve(rng)
    # the same draws from the generator, hence the same parameters, bit for bit
    assert curve.radius == ref["radius"]
    assert rng.random() == ref["next_draw"]
    assert curve.length == pytest.approx(ref["length"], abs=1e-12)
    s = np.array([0.0, 0.7, 2.5, 0.61 * curve.length])
    f = curve.frame(s)
    assert_allclose(np.array(f[:4]).T, ref["frames"], rtol=0, atol=1e-9)
    assert_allclose(curve._map(s), ref["t"], rtol=0, atol=1e-11)
    # the MPC's series is no longer than the original one
    assert len(curve._map.k) <= ref["terms"]


def test_the_eight_series_holds_only_the_harmonics_that_matter():
    # The eight's two lobes are images of each other half a lap apart (t(s + L/2) = t(s) + T/2),
    # so the periodic part of t(s) has only even harmonics: the series must hold none of the
    # vanishing odd ones, nor any harmonic below its 1e-13 T tolerance, since every term costs
    # the MPC's symbolic t(s) an evaluation.  (Its accuracy: test_t_of_s_inverts_the_arc_length,
    # and the table against the series: test_fourier_table_matches_the_series.)
    eight = FigureEight()
    series = eight._map
    s = np.linspace(0.0, eight.length / 2, 50)
    assert_allclose(series(s + eight.length / 2), series(s) + eight.period / 2, rtol=0, atol=1e-12)
    assert series.k.size > 0 and np.all(series.k % 2 == 0)
    assert np.all(np.hypot(series.a, series.b) > 1e-13 * eight.period)


def test_random_curve_distribution_stays_in_the_documented_ranges():
    """docs/paths.md: over seeds 0-1999, L in [6.31, 10.26] m, max |kappa| in [0.77, 2.13] 1/m,
    25-103 series terms, no rejected draw."""
    lengths, peaks, terms = [], [], []
    for seed in range(50):
        rng = np.random.default_rng(seed)
        curve = random_closed_curve(rng)
        next_draw = rng.random()
        assert next_draw == np.random.default_rng(seed).random(9)[8]  # one attempt: 8 draws
        lengths.append(curve.length)
        peaks.append(curve.max_curvature)
        terms.append(len(curve._map.k))
    assert 6.3 < min(lengths) and max(lengths) < 10.3
    assert 8.0 < np.mean(lengths) < 8.5
    assert 0.75 < min(peaks) and max(peaks) < 2.2
    assert 1.1 < np.mean(peaks) < 1.4
    assert 20 <= min(terms) and max(terms) <= 110


def _arc_length_by_quadrature(path, t):
    """s(t) by 30-node Gauss-Legendre quadrature of the speed on 64 panels of [0, t]."""
    x, w = np.polynomial.legendre.leggauss(30)
    edges = np.linspace(0.0, t, 65)
    half = 0.5 * np.diff(edges)
    nodes = (0.5 * (edges[:-1] + edges[1:]))[:, None] + half[:, None] * x
    return float(np.sum(half * (path._speed(nodes) @ w)))


@pytest.mark.parametrize(
    "make",
    [FigureEight, lambda: random_closed_curve(9), lambda: random_closed_curve(3)],
    ids=["eight", "random-9", "random-3"],
)
def test_t_of_s_inverts_the_arc_length(make):
    path = make()
    assert path.length == pytest.approx(_arc_length_by_quadrature(path, path.period), abs=1e-13)
    for s in np.linspace(0.0, path.length, 12)[1:-1] + 0.0123:
        t = float(path._map(s))
        speed = float(path._speed(np.array(t)))
        # the series' truncation (harmonics below 1e-13 T dropped) leaves ~2e-12 rad
        assert abs(_arc_length_by_quadrature(path, t) - s) / speed < 5e-12


def test_random_curve_series_evaluates_the_same_in_sx():
    xp = casadi_ops()
    for seed in (0, 9, 2024):
        curve = random_closed_curve(seed)
        sym = ca.SX.sym("s")
        fn = ca.Function("frame", [sym], list(curve.frame(sym, xp)))
        s = np.linspace(0.0, curve.length, 23)
        arr = curve.frame(s)
        for i, si in enumerate(s):
            assert_allclose([float(v) for v in fn(si)], [float(a[i]) for a in arr], rtol=0, atol=1e-9)


def test_max_curvature_is_the_analytic_peak():
    for seed in (0, 3, 2024):
        curve = random_closed_curve(seed)
        dense = float(np.max(np.abs(curve.frame(np.linspace(0.0, curve.length, 200001)).kappa)))
        assert dense <= curve.max_curvature <= dense * (1.0 + 1e-9)
    assert FigureEight().max_curvature == pytest.approx(3.28327, abs=1e-5)


def test_the_curvature_bound_decides_as_before_near_the_bound():
    """Just above the bound the old, sampled estimate decides, so a seed keeps its curve."""
    first = random_closed_curve(3)
    peak, sampled = first.max_curvature, _sampled_max_curvature(first)
    assert sampled < peak
    kept = random_closed_curve(3, max_curvature=0.5 * (sampled + peak))
    assert kept.radius == first.radius
    redrawn = random_closed_curve(3, max_curvature=sampled * (1.0 - 1e-12))
    assert redrawn.radius != first.radius and redrawn.max_curvature <= sampled


def test_a_curvature_bound_no_curve_can_meet_is_a_value_error():
    """A bound below a circle's own curvature (1 / radius) can never be met: one line, not a loop."""
    from omr_gym.paths import random_closed_curve

    with pytest.raises(ValueError, match=r"max_curvature=0.01 1/m is too small for radius_range=\(1.0, 1.6\) m"):
        random_closed_curve(0, max_curvature=0.01)
