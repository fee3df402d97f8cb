"""The single env's observation clip: exactly min(max(o, low), high) per entry, in float32."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from omr_gym.backend import MATH
from omr_gym.config import make_config
from omr_gym.dynamics import State, evaluate_law
from omr_gym.observation import observation_space, observe
from omr_gym.path_spec import make_path


def _evaluation(x: float, y: float, theta: float, s: float):  # type: ignore[no-untyped-def]
    return evaluate_law(State(x, y, theta, s), make_path("eight"), make_config(), MATH)


@pytest.mark.parametrize("observation", ["errors", "extended"])
def test_observation_is_the_builtin_clip(observation: str) -> None:
    config = make_config(observation=observation)
    space = observation_space(config)
    low, high = space.low.tolist(), space.high.tolist()
    path = make_path("eight")
    rng = np.random.default_rng(0)
    for _ in range(200):
        x, y = rng.uniform(-6.0, 6.0, 2)  # far off the path too: the errors are clipped
        theta, s = rng.uniform(-10.0, 10.0), rng.uniform(0.0, 30.0)
        ev = _evaluation(float(x), float(y), float(theta), float(s))
        u_feasible = float(rng.choice([0.0, 0.1, 10.0, math.inf]))
        got = observe(config, path, ev, theta, s, u_feasible, low, high, MATH)
        values = [ev.x_e, ev.y_e, ev.theta_e]
        if observation == "extended":
            values = observe(config, path, ev, theta, s, u_feasible, [-math.inf] * 10, [math.inf] * 10, MATH).tolist()
        expected = np.array([min(max(o, lo), hi) for o, lo, hi in zip(values, low, high, strict=True)], np.float32)
        assert got.dtype == np.float32 and got.tobytes() == expected.tobytes()


def test_nan_passes_the_clip_and_a_length_mismatch_raises() -> None:
    config = make_config()
    ev = _evaluation(0.0, 0.0, 0.0, 0.0)._replace(x_e=math.nan, y_e=-0.0, theta_e=5.0)
    path = make_path("eight")
    got = observe(config, path, ev, 0.0, 0.0, 1.0, [-1.0, 0.0, -1.0], [1.0, 1.0, 1.0], MATH)
    assert math.isnan(got[0]) and math.copysign(1.0, got[1]) == -1.0 and got[2] == 1.0
    with pytest.raises(ValueError, match="observation values"):
        observe(config, path, ev, 0.0, 0.0, 1.0, [-1.0, -1.0], [1.0, 1.0], MATH)
    history = deque([0.1, 0.2])
    got = observe(config, path, ev, 0.0, 0.0, 1.0, [-1.0] * 5, [1.0, 1.0, 1.0, 0.05, 1.0], MATH, history)
    assert got[3:].tolist() == [np.float32(0.05), np.float32(0.2)]  # the commands in flight, clipped too
