"""The compiled stages (omr_gym.kernel) compute what the functions they were traced from compute, bit for bit.

tests/step_trace.py checks whole episodes against a recording; these check each stage on
its own against its own function, on states that take every branch (inside and over the
wheel limit, NaN), and the tracer's rules: a test on a value becomes a branch, code that
needs a value is refused, a user's code is not traced, and an env without its compiled
stages (pickled, copied, given a new path) compiles them again.
"""

from __future__ import annotations

import copy
import functools
import math
import pickle

import gymnasium as gym
import numpy as np
import pytest
from conftest import STAGE_CONFIGS

from omr_gym import ENV_ID
from omr_gym.backend import MATH
from omr_gym.closed_loop import episode_end
from omr_gym.control_law import max_feasible_speed
from omr_gym.cost import stage_cost
from omr_gym.dynamics import State, advance, evaluate_law
from omr_gym.info import nominal_step_info
from omr_gym.kernel import MAX_TESTS, Untraceable, compile_stage, env_stages
from omr_gym.observation import observe
from omr_gym.paths import Circle, FigureEight, FunctionOrientation

CONFIGS = [*STAGE_CONFIGS, {"path": "random"}, {"perturbation": "realistic"}]


def same(a, b) -> bool:
    """Equal to the bit, of the same types (named tuples, dicts and arrays field by field)."""
    if isinstance(a, dict):
        return type(b) is dict and list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, np.ndarray):
        return type(b) is np.ndarray and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, float) and math.isnan(a):
        return type(a) is type(b) and math.isnan(b)
    return type(a) is type(b) and a == b


def states(path, n=300):
    """States near the path and far from it, at every part of it, and one of NaNs."""
    rng = np.random.default_rng(0)
    out = []
    for s in rng.uniform(0.0, 3.0 * path.length if path.closed else path.length, n):
        f = path.frame(float(s), MATH)
        scale = rng.choice([0.01, 0.3, 2.0])
        out.append(
            State(
                float(f.x + scale * rng.normal()),
                float(f.y + scale * rng.normal()),
                float(f.theta_d + rng.uniform(-4.0, 4.0)),
                float(s),
            )
        )
    return [*out, State(math.nan, 0.0, 0.0, 1.0)]


@pytest.mark.parametrize("kwargs", CONFIGS, ids=[str(c) or "paper" for c in CONFIGS])
def test_every_compiled_stage_computes_what_its_function_computes(kwargs):
    env = gym.make(ENV_ID, **kwargs).unwrapped
    env.reset(seed=1)
    cfg, path, stages = env.config, env.path, env._stages
    low, high = env._obs_low, env._obs_high
    nominal = env._plant is None
    compiled = {name for name, f in zip(stages._fields, stages, strict=True) if not isinstance(f, functools.partial)}
    assert {"law", "end"} <= compiled  # every project path and preset traces these
    if nominal:
        assert {"cost", "move", "info"} <= compiled
    drive = env._drive
    speeds = [0.0, 0.05, 0.2, 0.4, 1.5]  # within the limit, at it, over it
    for state in states(path):
        ev = evaluate_law(state, path, cfg, MATH)
        u_feasible = max_feasible_speed(ev.law, cfg.robot.q_max, MATH)
        expected = (ev, u_feasible, observe(cfg, path, ev, state.theta, state.s, u_feasible, low, high, MATH))
        assert same(stages.law(state), expected), state
        assert same(stages.end(ev, state.s), episode_end(cfg, path, ev, state.s, MATH))
        if not nominal:
            continue
        for u in speeds:
            cost = stage_cost(cfg, ev, u, MATH)
            assert same(stages.cost(ev, u, None), cost), (state, u)
            moved = advance(state, u, ev.law, cfg, env._saturation, drive, MATH)
            assert same(stages.move(state, u, ev.law, drive), moved), (state, u)
            args = (state, ev, u_feasible, moved, cost, u, ev.law.k_s, u, False, True)
            expected_info = nominal_step_info(*args, cfg.robot.q_max, cfg.robot.wheel_distance)
            assert same(stages.info(*args), expected_info)


def test_a_test_on_a_value_is_traced_on_both_sides():
    def stage(xp, x, y):
        z = x * 2.0 if x > y else x - y
        return (z + 1.0) if z < 3.0 else xp.sqrt(z)

    compiled = compile_stage(stage, [0.0, 0.0], name="both")
    assert compiled.__source__.count("if ") >= 3
    for x, y in [(2.0, 1.0), (0.5, 1.0), (5.0, 1.0), (math.nan, 1.0), (1.0, 1.0)]:
        assert same(compiled(x, y), stage(MATH, x, y))


def test_code_that_needs_a_value_is_refused():
    with pytest.raises(Untraceable):
        compile_stage(lambda xp, x: [1.0, 2.0][int(x)], [0.0], name="index")
    with pytest.raises(Untraceable):
        compile_stage(lambda xp, x: np.sin(x), [0.0], name="numpy")

    def tests(xp, x):
        for k in range(MAX_TESTS + 1):
            x = x + 1.0 if x > k else x
        return x

    with pytest.raises(Untraceable, match="nested tests"):
        compile_stage(tests, [0.0], name="many")


def test_a_users_orientation_is_not_traced_and_steps_as_before():
    calls = []

    def theta_d(s):
        calls.append(1)  # state of the user's: a trace would run it once and keep its result
        return 0.1 * s

    orientation = FunctionOrientation(theta_d, lambda s: 0.1 + 0.0 * s)
    env = gym.make(ENV_ID, path=FigureEight(orientation=orientation)).unwrapped
    assert isinstance(env._stages.law, functools.partial)
    env.reset(seed=0)
    before = len(calls)
    env.step(np.array([0.2], np.float32))
    assert len(calls) > before  # the user's function runs at every step


def test_an_env_compiles_again_when_copied_pickled_or_given_a_new_path():
    env = gym.make(ENV_ID)
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.array([0.3], np.float32))
    for make_clone in (lambda e: pickle.loads(pickle.dumps(e)), copy.deepcopy):
        clone = make_clone(env)
        assert not isinstance(clone.unwrapped._stages.law, functools.partial)
        for _ in range(20):
            a, b = env.step(np.array([0.25], np.float32)), clone.step(np.array([0.25], np.float32))
            assert same(a[4], b[4]) and same(a[0], b[0]) and a[1] == b[1]
    raw = env.unwrapped
    raw.path = Circle(0.8)  # by hand, mid-episode: the next evaluation is on the new path
    stepped = raw.step(np.array([0.2], np.float32))
    assert raw._stages_path is raw.path
    reference = evaluate_law(raw._measured, raw.path, raw.config, MATH)
    assert same(raw._ev, reference) and stepped[4]["s"] == raw._measured.s


def test_the_compiled_stages_are_one_configuration_s():
    # Two envs of different gains get different code; the same configuration the same code.
    a = env_stages(*_stage_args(gym.make(ENV_ID).unwrapped))
    b = env_stages(*_stage_args(gym.make(ENV_ID).unwrapped))
    c = env_stages(*_stage_args(gym.make(ENV_ID, gains={"k1": 2.0}).unwrapped))
    assert a.law.__source__ == b.law.__source__ != c.law.__source__


def _stage_args(env):
    return env.config, env.path, env._saturation, env._plant is None, env._obs_low, env._obs_high
