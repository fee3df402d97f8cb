"""The env's renderer: fixed-shape uint8 frames that follow the robot, headless."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest

import omr_gym
from omr_gym import ENV_ID
from omr_gym.render import FRAME_SIZE, Renderer, wheel_positions
from omr_gym.robot import RobotParams, wheel_jacobian


@pytest.fixture
def env():
    e = gym.make(ENV_ID, render_mode="rgb_array", saturation="none")
    yield e
    e.close()


def test_rgb_array_frames_have_fixed_shape_and_follow_the_robot(env):
    env.reset(options={"scenario": "paper"})
    first = env.render()
    again = env.render()
    assert first.dtype == np.uint8
    assert first.shape == (*FRAME_SIZE, 3)
    np.testing.assert_array_equal(first, again)  # same state, same picture
    for _ in range(40):
        env.step(0.2)
    moved = env.render()
    assert moved.shape == first.shape and moved.dtype == np.uint8
    changed = np.any(moved != first, axis=-1)
    assert changed.sum() > 200  # the robot (about 40 px across) and the virtual vehicle moved
    assert len(np.unique(moved.reshape(-1, 3), axis=0)) > 10  # not a blank canvas


def test_frame_changes_with_heading_alone():
    e = gym.make(ENV_ID, render_mode="rgb_array")
    try:
        e.reset(options={"pose": (0.5, 0.5, 0.0), "s": 1.0})
        a = e.render()
        e.reset(options={"pose": (0.5, 0.5, math.pi / 2), "s": 1.0})
        b = e.render()
    finally:
        e.close()
    changed = np.argwhere(np.any(a != b, axis=-1))
    assert len(changed) > 20
    # Only the robot turned: the changed pixels stay within a small box around it.
    span = changed.max(axis=0) - changed.min(axis=0)
    assert np.all(span < 0.25 * np.array(FRAME_SIZE))


def test_new_path_after_reset_is_drawn():
    e = gym.make(ENV_ID, path="random", render_mode="rgb_array")
    try:
        e.reset(seed=1)
        a = e.render()
        e.reset(seed=2)
        b = e.render()
    finally:
        e.close()
    assert a.shape == b.shape
    assert np.any(a != b, axis=-1).sum() > 1000  # a different curve


def test_human_mode_without_display_renders_off_screen(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    e = gym.make(ENV_ID, render_mode="human")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            e.reset(options={"scenario": "paper"})
            e.step(0.2)
            assert e.render() is None
        assert any("off-screen" in str(w.message) for w in caught)
    finally:
        e.close()


def test_renderer_draws_a_path_frame_directly():
    path = omr_gym.make_path("circle")
    r = Renderer(path, RobotParams(), human=False)
    try:
        frame = path.frame(np.array(0.3))
        img = r.draw((1.0, 0.2, 0.1, 0.3), frame)
        assert img.shape == (*FRAME_SIZE, 3) and img.dtype == np.uint8
    finally:
        r.close()


@pytest.mark.parametrize("robot", [RobotParams(), RobotParams(wheel_distance=0.3, wheel_angle=math.pi / 5)])
def test_wheels_sit_where_rotation_drives_them_along_their_rows(robot):
    p, n = wheel_positions(robot)
    L = robot.wheel_distance
    np.testing.assert_allclose(np.hypot(p[:, 0], p[:, 1]), L)
    np.testing.assert_allclose(n, wheel_jacobian(robot)[:, :2])
    # The contact velocity of a unit rotation, omega x p_i = (-p_y, p_x), rolls wheel i at L_w
    # (the third column of Eq. 4).
    np.testing.assert_allclose(np.sum(np.stack([-p[:, 1], p[:, 0]], axis=1) * n, axis=1), L)
    if robot == RobotParams():
        angles = np.degrees(np.arctan2(p[:, 1], p[:, 0])) % 360.0
        np.testing.assert_allclose(angles, [300.0, 60.0, 180.0], atol=1e-9)
