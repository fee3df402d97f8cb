"""Wheel kinematics against the paper's own numbers (Section 2)."""

import math

import numpy as np
import pytest
from numpy.testing import assert_allclose

from omr_gym.robot import (
    RobotParams,
    body_from_wheels,
    body_to_world,
    wheel_jacobian,
    wheel_speeds,
    wheels_to_body_matrix,
)

PAPER = RobotParams()


def test_paper_parameters():
    assert PAPER.wheel_distance == 0.2
    assert PAPER.wheel_angle == pytest.approx(math.pi / 6)
    assert PAPER.q_max == 0.3


def test_p0_is_the_inverse_of_eq4_and_matches_eq6():
    J = wheel_jacobian(PAPER)
    P0 = wheels_to_body_matrix(PAPER)
    assert_allclose(P0 @ J, np.eye(3), atol=1e-15)
    assert_allclose(np.linalg.inv(J), P0, rtol=1e-13, atol=1e-15)
    r3, L = math.sqrt(3.0) / 3.0, PAPER.wheel_distance
    paper_p0 = np.array([[r3, -r3, 0.0], [1 / 3, 1 / 3, -2 / 3], [1 / (3 * L)] * 3])
    assert_allclose(P0, paper_p0, rtol=1e-14, atol=1e-15)


@pytest.mark.parametrize("delta", [0.2, math.pi / 6, 0.9, 1.3])
def test_p0_is_the_inverse_for_any_wheel_angle(delta):
    robot = RobotParams(wheel_angle=delta, wheel_distance=0.17)
    assert_allclose(wheels_to_body_matrix(robot) @ wheel_jacobian(robot), np.eye(3), atol=1e-14)


def test_componentwise_functions_agree_with_the_matrices():
    rng = np.random.default_rng(0)
    body = rng.normal(size=(50, 3))
    q = np.stack(wheel_speeds(body[:, 0], body[:, 1], body[:, 2], PAPER), axis=-1)
    assert_allclose(q, body @ wheel_jacobian(PAPER).T, atol=1e-15)
    back = np.stack(body_from_wheels(q[:, 0], q[:, 1], q[:, 2], PAPER), axis=-1)
    assert_allclose(back, body, atol=1e-14)


def test_rotational_limit_is_1_5_rad_per_s():
    assert PAPER.max_rotational_speed == pytest.approx(1.5)
    q = np.array(wheel_speeds(0.0, 0.0, 1.5, PAPER))
    assert_allclose(np.abs(q), PAPER.q_max)


def test_translational_hexagon_circumradius_is_0_3464_not_0_4():
    """Paper error 2: with omega = 0 the feasible (u, v) set is a hexagon of radius 0.2 sqrt(3)."""
    radius = PAPER.max_translational_speed
    assert radius == pytest.approx(0.2 * math.sqrt(3.0), rel=1e-12)
    assert radius == pytest.approx(0.3464, abs=1e-4)
    # Brute force over directions: the largest feasible speed along each direction.
    angles = np.linspace(0.0, 2.0 * np.pi, 72001)
    dirs = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=-1)
    g = np.max(np.abs(dirs @ wheel_jacobian(PAPER).T), axis=-1)
    assert np.max(PAPER.q_max / g) == pytest.approx(radius, rel=1e-6)
    assert np.min(PAPER.q_max / g) == pytest.approx(PAPER.q_max, rel=1e-6)  # the inradius
    assert np.max(PAPER.q_max / g) < 0.4


def test_worked_example_erratum():
    """Paper error 1: u_R = 0.2, phi = 90 deg, theta = 0, omega = 2 gives 0.5, 0.5, 0.2."""
    u_R, phi, theta, omega = 0.2, math.pi / 2, 0.0, 2.0
    u, v = u_R * math.cos(phi - theta), u_R * math.sin(phi - theta)  # Eq. 3
    q = wheel_speeds(u, v, omega, PAPER)
    assert_allclose(q, [0.5, 0.5, 0.2], atol=1e-12)
    assert not np.allclose(q[:2], 0.5732, atol=1e-3)
    assert max(abs(qi) for qi in q[:2]) > PAPER.q_max  # wheels 1 and 2 exceed the limit, as the paper says


def test_body_to_world_rotates_by_theta():
    vx, vy = body_to_world(1.0, 0.0, math.pi / 2)
    assert_allclose([vx, vy], [0.0, 1.0], atol=1e-15)
    vx, vy = body_to_world(np.array([0.3]), np.array([0.4]), np.array([1.1]))
    assert_allclose(np.hypot(vx, vy), 0.5)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"wheel_distance": 0.0}, "wheel_distance"),
        ({"q_max": -1.0}, "q_max"),
        ({"q_max": float("nan")}, "q_max"),
        ({"wheel_angle": 2.0}, "wheel_angle"),
    ],
)
def test_bad_robot_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RobotParams(**kwargs)
