"""The MPC expert from hard starts: far off the path, any heading, it reaches the path and keeps moving.

Without a terminal cost, stopping is a stationary point of the finite horizon's cost wherever
every move first raises the weighted errors of the next N steps (x_e turning into y_e as the
path frame rotates); the robot parked there and the env, which only ends an episode beyond
``max_distance``, never said so.  The starts below are ones that parked it (the first two
from the figure-eight and the 5 cm circle, the rest from ``benchmarks/mpc_hard_starts.py``
with ``--terminal-weight 0``; the last one also parked it with V_f, until the progress bound);
each must end within 5 cm of the path, still moving.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent
from omr_gym.paths import Circle, random_closed_curve

STEPS = 1200
TOLERANCE = 0.05  # m


def start_path(spec):
    """The env's ``path`` argument for a start's path spec."""
    kind, value = spec
    if kind == "circle":
        return Circle(value)
    if kind == "random":
        return random_closed_curve(value)
    return kind


#: (path spec, pose (x, y, theta), s0): starts where the formulation without V_f parked the robot.
HARD_STARTS = [
    pytest.param(("eight", None), (-0.027784, -1.79286, 5.486397), 11.12091, id="eight"),
    pytest.param(("circle", 0.05), (-0.519922, -0.400057, 6.121863), 0.160794, id="circle-5cm"),
    pytest.param(("circle", 0.05), (-0.59125, -0.405079, 3.193516), 0.200107, id="circle-5cm-b"),
    pytest.param(("eight", None), (2.39285, 1.384487, 5.904674), 1.73728, id="eight-b"),
    pytest.param(("eight", None), (-2.364823, 1.571888, 4.963433), 7.97567, id="eight-c"),
    pytest.param(("random", 18), (1.281132, -0.621848, 6.122018), 6.03902, id="random-18"),
    pytest.param(("circle", 0.0357), (-0.693997, -0.837696, 7.129413), 0.09016, id="circle-3.6cm"),
    # heading error 2.4 rad: the wheel limit holds u_R near 0.05 m/s, and V_f alone would
    # postpone moving; the progress bound on u_0 is what moves the robot here
    pytest.param(("circle", 0.0626), (-1.223409, -0.304002, 7.122843), 0.13429, id="circle-6cm-heading"),
]


def run_episode(env, agent, pose, s0, steps=STEPS):
    """Roll out from (pose, s0) with float32 actions; returns (distance, last u_R, terminated, saturated)."""
    obs, info = env.reset(options={"pose": pose, "s": s0})
    agent.reset()
    u, terminated, saturated = math.nan, False, 0
    for _ in range(steps):
        u = agent.act(obs, info)
        obs, _, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
        saturated += bool(info["saturated"])
        if terminated or truncated:
            break
    x_e, y_e, _ = info["tracking_errors"]
    return math.hypot(x_e, y_e), u, terminated, saturated


@pytest.mark.parametrize("horizon", [3, 15])
@pytest.mark.parametrize(("path", "pose", "s0"), HARD_STARTS)
def test_hard_start_reaches_the_path_and_keeps_moving(path, pose, s0, horizon):
    env = gym.make("OMRPathFollow-v0", path=start_path(path), saturation="clip")
    agent = MPCAgent.from_env(env, horizon=horizon, jit=False)
    distance, u, terminated, saturated = run_episode(env, agent, pose, s0)
    assert not terminated
    assert distance <= TOLERANCE and u > 0.0
    assert saturated == 0
    assert agent.stats()["steps"] == STEPS
    if path[1] == 0.0626 and horizon == 15:  # the wheel-limited start: the progress bound moved MPC15
        assert agent.stats()["progress_bound_steps"] > 0


def test_without_the_progress_bound_a_slow_start_is_postponed():
    """Where the wheel limit holds u_R far below u_ref, V_f falls more slowly than the stage cost
    rises, and "stop now, move later" is optimal for the horizon at every step."""
    env = gym.make("OMRPathFollow-v0", path=Circle(0.0626), saturation="clip")
    agent = MPCAgent.from_env(env, horizon=15, jit=False, progress_speed=0.0)
    distance, u, terminated, _ = run_episode(env, agent, (-1.223409, -0.304002, 7.122843), 0.13429, steps=40)
    assert not terminated and u < 1e-9 and distance > 1.2
    assert agent.stats()["progress_bound_steps"] == 0 and agent.stats()["failures"] == 0


def test_without_the_terminal_cost_the_robot_parks():
    """The cause, kept visible: the paper's cost alone stops the robot 1.33 m off the eight."""
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=3, jit=False, terminal_weight=0.0, progress_speed=0.0)
    # The env notices the stand-still and says so (once, after 5 s at u_R = 0).
    with pytest.warns(UserWarning, match="u_R has been at most a thousandth of u_ref for 100 steps"):
        distance, u, terminated, _ = run_episode(env, agent, (-0.027784, -1.79286, 5.486397), 11.12091, steps=200)
    assert not terminated and u < 1e-9 and distance > 1.3
