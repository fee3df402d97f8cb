"""Eq. 7, Eq. 9, the closed loop Eq. 10 (with the corrected sign) and the feasible speed."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from omr_gym.backend import MATH, wrap_angle
from omr_gym.config import make_config
from omr_gym.control_law import ControlGains, control_law, max_feasible_speed, tracking_errors
from omr_gym.dynamics import State, closed_loop_step
from omr_gym.paths import Circle, FigureEight, TangentOrientation
from omr_gym.robot import RobotParams

ROBOT, GAINS = RobotParams(), ControlGains()
EIGHT = FigureEight()
TANGENT_EIGHT = FigureEight()

finite = st.floats(-1e3, 1e3, allow_nan=False)


@given(finite)
def test_wrap_angle_lands_in_half_open_interval(a):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9)
    assert math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
    assert wrap_angle(a, MATH) == pytest.approx(w, abs=1e-12)


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(1.5 * math.pi - 0.25 * math.pi - 1.5 * math.pi) == pytest.approx(-math.pi / 4)


def test_tracking_errors_of_a_point_ahead_and_left_of_the_path():
    f = EIGHT.frame(np.array(1.0))
    c, s = math.cos(float(f.phi)), math.sin(float(f.phi))
    x, y = float(f.x) + 0.3 * c - 0.2 * s, float(f.y) + 0.3 * s + 0.2 * c
    x_e, y_e, theta_e = tracking_errors(x, y, 1.5 * math.pi + 0.1, f)
    assert_allclose([x_e, y_e, theta_e], [0.3, 0.2, 0.1], atol=1e-12)


def test_law_by_hand():
    """Eq. 9 at one state, term by term."""
    path = Circle(1.0, orientation=TangentOrientation())
    f = path.frame(np.array(0.5))
    x_e, y_e, theta_e, theta = 0.1, -0.2, 0.3, 2.0
    law = control_law(x_e, y_e, theta_e, theta, f, GAINS, ROBOT)
    sigma = math.asin(0.8 * y_e / (abs(y_e) + 0.01))
    k_s = 1.1 * x_e + math.cos(sigma)
    omega = -10.0 * theta_e + 1.0 * k_s  # d theta_d / ds = kappa = 1 on the unit circle
    heading = float(f.phi) - sigma - theta
    assert float(law.k_s) == pytest.approx(k_s)
    assert float(law.omega) == pytest.approx(omega)
    assert_allclose([law.u, law.v], [math.cos(heading), math.sin(heading)])
    J = np.array([[math.cos(math.pi / 6), 0.5, 0.2], [-math.cos(math.pi / 6), 0.5, 0.2], [0, -1, 0.2]])
    assert_allclose([law.q1, law.q2, law.q3], J @ [math.cos(heading), math.sin(heading), omega], atol=1e-12)


@pytest.mark.parametrize("y_e", [-0.3, -0.01, 0.02, 0.4])
def test_closed_loop_y_e_rate_has_minus_sin_sigma(y_e):
    """Paper error 4: with phi = phi_d - sigma, y_e' = (-k_s kappa x_e - sin sigma) u_R (Eq. 10 says +)."""
    s, x_e = 2.0, 0.05
    f = EIGHT.frame(np.array(s))
    c, sn = math.cos(float(f.phi)), math.sin(float(f.phi))
    x, y = float(f.x) + x_e * c - y_e * sn, float(f.y) + x_e * sn + y_e * c
    theta, u_R, dt = float(f.theta_d), 0.2, 1e-6
    config = make_config(robot=ROBOT, gains=GAINS, dt=dt)
    ev, out = closed_loop_step(State(x, y, theta, s), u_R, EIGHT, config)
    y_e_next = tracking_errors(out.x, out.y, out.theta, EIGHT.frame(np.array(out.s)))[1]
    rate = (y_e_next - y_e) / dt
    sigma = math.asin(0.8 * y_e / (abs(y_e) + 0.01))
    k_s = float(ev.law.k_s)
    expected = (-k_s * float(f.kappa) * x_e - math.sin(sigma)) * u_R
    assert rate == pytest.approx(expected, rel=1e-4, abs=1e-7)
    assert rate * y_e < 0  # converges towards the path


states = st.tuples(
    st.floats(0.0, 12.8),
    st.floats(-1.0, 1.0),
    st.floats(-1.0, 1.0),
    st.floats(-math.pi, math.pi),
    st.floats(-4.0, 4.0),
)


@settings(max_examples=300, deadline=None)
@given(states)
def test_max_feasible_speed_is_the_largest_feasible_u_R(state):
    s, x_e, y_e, theta_e, theta_off = state
    TANGENT_EIGHT.orientation = TangentOrientation(theta_off)
    f = TANGENT_EIGHT.frame(np.array(s))
    theta = float(f.theta_d) + theta_e
    law = control_law(x_e, y_e, theta_e, theta, f, GAINS, ROBOT)
    u_star = float(max_feasible_speed(law, ROBOT.q_max))
    g = np.abs([float(law.q1), float(law.q2), float(law.q3)])
    assert u_star > 0
    assert np.max(g * u_star) == pytest.approx(ROBOT.q_max, rel=1e-12)
    assert np.max(g * u_star * (1 + 1e-9)) > ROBOT.q_max
    assert np.all(g * u_star * (1 - 1e-12) <= ROBOT.q_max)


@pytest.mark.parametrize(
    "kwargs, match", [({"k2": 1.0}, "k2"), ({"k1": 0.0}, "k1"), ({"eps": -1}, "eps"), ({"k3": float("inf")}, "k3")]
)
def test_bad_gains(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ControlGains(**kwargs)
