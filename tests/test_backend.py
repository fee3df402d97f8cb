"""The float fast paths return exactly what the code they replace returned."""

from __future__ import annotations

import copy
import dataclasses
import itertools
import math
import pickle

import casadi
import numpy as np

from omr_gym.backend import MATH, NUMPY, Columns, casadi_ops, columns, wrap_angle
from omr_gym.closed_loop import episode_end
from omr_gym.config import make_config
from omr_gym.control_law import LawOutput
from omr_gym.cost import StageCost, stage_cost
from omr_gym.dynamics import Advance, LawEvaluation, State, advance, evaluate_law
from omr_gym.info import EpisodeEnd
from omr_gym.path_spec import make_path
from omr_gym.paths import PathFrame
from omr_gym.robot import RobotParams, body_from_wheels, wheel_speeds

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


def test_robot_wheel_terms_are_computed_once_and_survive_copies() -> None:
    robot = RobotParams(wheel_angle=0.4)
    c, s, L = math.cos(0.4), math.sin(0.4), 0.2
    assert robot._wheel_terms == (c, s, L)
    assert wheel_speeds(0.1, 0.2, 0.3, robot) == (
        c * 0.1 + s * 0.2 + L * 0.3,
        -c * 0.1 + s * 0.2 + L * 0.3,
        -0.2 + L * 0.3,
    )
    assert body_from_wheels(0.1, 0.2, 0.3, robot)[0] == (0.1 - 0.2) / (2.0 * c)
    for other in (pickle.loads(pickle.dumps(robot)), copy.deepcopy(robot)):
        assert other == robot and hash(other) == hash(robot) and other._wheel_terms == robot._wheel_terms
    moved = dataclasses.replace(robot, wheel_angle=0.5)  # a new robot computes its own terms
    assert moved._wheel_terms[0] == math.cos(0.5)
    assert dataclasses.asdict(robot) == {"wheel_distance": 0.2, "wheel_angle": 0.4, "q_max": 0.3}


def test_named_results_have_every_field_on_every_backend() -> None:
    config, path = make_config(wheel_penalty=1.0), make_path("eight")
    ca = casadi_ops()
    for xp, value in ((MATH, 0.3), (NUMPY, np.full(4, 0.3)), (ca, casadi.SX.sym("v"))):
        state = State(value, value, value, value)
        ev = evaluate_law(state, path, config, xp)
        moved = advance(state, value, ev.law, config, xp=xp)
        results = [ev, ev.frame, ev.law, moved, stage_cost(config, ev, 10.0 * value, xp)]
        if xp is not ca:
            results.append(episode_end(config, path, ev, value, xp))
        for result in results:
            assert type(result) in (LawEvaluation, PathFrame, LawOutput, Advance, StageCost, EpisodeEnd)
            assert len(result) == len(type(result)._fields)
            assert result == type(result)(*result)  # the class's own constructor gives the same tuple


def test_stacking_columns_gives_a_copy_of_their_array_and_what_stacking_the_views_gives():
    array = np.random.default_rng(0).normal(size=(5, 3))
    array[1, 2], array[3, 0] = -0.0, np.nan
    cols = columns(array)
    assert isinstance(cols, Columns) and len(cols) == 3
    q1, q2, q3 = cols  # a Triple like any other
    np.testing.assert_array_equal(q2, array[:, 1])
    stacked = NUMPY.stack(cols)
    again = NUMPY.stack(tuple(cols))  # the views stacked by column assignments
    assert stacked is not array and not np.shares_memory(stacked, array)
    assert stacked.dtype == again.dtype == np.float64 and stacked.flags.c_contiguous
    assert stacked.tobytes() == again.tobytes() == array.tobytes()  # bit for bit, signed zero and NaN included
    stacked[0, 0] = 7.0
    assert array[0, 0] != 7.0
