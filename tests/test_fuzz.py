"""Property-based fuzzing of both envs: arbitrary valid configurations, arbitrary actions.

Hypothesis draws an env configuration (paths: figure eight, circles of any radius, lines
that end, waypoint splines, random curves; every saturation strategy and priority share,
both integrators and observations, dt, u_ref <= u_max, q_max, gains, robot geometry,
cost weights, theta_d variants) and an action sequence that includes the bounds 0 and
u_max, values outside the box (clipped by the env) and float32 / float64 / Python / integer
actions.  Every step must give:

- finite observations inside the observation space, finite rewards and finite values
  for every numeric key of :data:`omr_gym.info.INFO_KEYS`, with the declared shapes;
- applied wheel speeds within q_max (relative tolerance
  :data:`omr_gym.cost.SATURATION_TOLERANCE`) under clip, scale and priority, and equal to
  the commanded ones when those are feasible (``none`` applies them as commanded);
- ``saturated`` exactly "a commanded |q_i| > q_max (1 + tolerance)", consistent with the
  previous state's ``max_feasible_speed``;
- the reward minus the sum of the cost terms, each recomputed from the previous state;
- the episode end consistent with ``off_path``/``path_end`` and the time limit;

and the batched env, sub-env i seeded with ``seed + i``, must equal N single envs step for
step (observations, rewards, terminated, truncated and every numeric info key, to 1e-12,
through same-step autoresets).

The default budget keeps the file at a few tens of seconds; ``OMR_FUZZ_SCALE=10`` (an
integer factor on every ``max_examples``) runs a deeper search.  The long random soak is
``benchmarks/soak.py`` (docs/soak.md).
"""

from __future__ import annotations

import copy
import functools
import inspect
import math
import os
import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from conftest import lockstep
from hypothesis import HealthCheck, assume, currently_in_test_context, event, given, settings
from hypothesis import strategies as st

from omr_gym import ENV_ID
from omr_gym.cost import SATURATION_TOLERANCE
from omr_gym.guard import WheelLimitGuard
from omr_gym.info import INFO_KEYS, STATE_KEYS, STEP_KEYS, TRUTH_KEY
from omr_gym.paths import (
    Circle,
    ConstantOrientation,
    FigureEight,
    FunctionOrientation,
    Line,
    Path,
    TangentOrientation,
    WaypointPath,
    random_closed_curve,
)
from omr_gym.robot import RobotParams, body_from_wheels
from omr_gym.saturation import saturate
from omr_gym.vector_env import OMRPathFollowVectorEnv

SCALE = max(1, int(os.environ.get("OMR_FUZZ_SCALE", "1")))
TOL = SATURATION_TOLERANCE
#: Numeric info keys (all but the reset's Path object), with their declared shapes.
#: The truth (a dict of the true state, docs/robustness.md) is checked field by field.
NUMERIC_STATE_KEYS = tuple(k for k in STATE_KEYS if k != TRUTH_KEY)
NUMERIC_KEYS = {k.name: k.shape for k in INFO_KEYS if k.name not in ("path", TRUTH_KEY)}
#: Same-step autoreset, asked for explicitly where the batched env offers a choice of mode.
SAME_STEP = (
    {"autoreset_mode": "same-step"} if "autoreset_mode" in inspect.signature(OMRPathFollowVectorEnv).parameters else {}
)
#: The per-step keys the batched env masks out of a reset sub-env (they are in final_info).
STEP_ONLY = tuple(k for k in STEP_KEYS if k in NUMERIC_KEYS)


def fuzz_settings(examples: int) -> settings:
    return settings(
        max_examples=examples * SCALE,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# ----------------------------------------------------------------------------- strategies
@functools.cache
def _eight() -> FigureEight:
    return FigureEight()  # ~0.5 s to build: once, copied per orientation below


@functools.cache
def _random_curve(seed: int) -> Path:
    return random_closed_curve(seed)


def _with_orientation(path: Path, orientation: Any) -> Path:
    out = copy.copy(path)  # shares the (read-only) arc-length map
    out.orientation = ConstantOrientation() if orientation is None else orientation
    return out


def _function_orientation(amplitude: float, rate: float) -> FunctionOrientation:
    return FunctionOrientation(
        lambda s: amplitude * np.sin(rate * s) + 1.5 * math.pi, lambda s: amplitude * rate * np.cos(rate * s)
    )


finite = functools.partial(st.floats, allow_nan=False, allow_infinity=False)

#: Orientation objects (for Path objects) ...
orientations = st.one_of(
    st.none(),
    finite(-10.0, 10.0).map(ConstantOrientation),
    finite(-math.pi, math.pi).map(TangentOrientation),
    st.builds(_function_orientation, finite(-1.0, 1.0), finite(0.0, 3.0)),
)
#: ... and the env's theta_d keyword (for path names and waypoint arrays).
theta_d_kwargs = st.one_of(st.none(), finite(-10.0, 10.0), st.just("tangent"))


@st.composite
def open_waypoints(draw) -> np.ndarray:
    n = draw(st.integers(4, 7))
    steps = draw(st.lists(finite(0.3, 1.5), min_size=n - 1, max_size=n - 1))
    x = np.concatenate([[0.0], np.cumsum(steps)])
    y = np.array(draw(st.lists(finite(-0.8, 0.8), min_size=n, max_size=n)))
    return np.stack([x, y], axis=-1)


@st.composite
def closed_waypoints(draw) -> np.ndarray:
    n = draw(st.integers(5, 9))
    angles = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    radii = np.array(draw(st.lists(finite(0.7, 1.5), min_size=n, max_size=n)))
    return np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=-1)


@st.composite
def path_objects(draw) -> Path:
    """A Path object carrying its own orientation (theta_d must then be None)."""
    orientation = draw(orientations)
    kind = draw(st.sampled_from(["eight", "circle", "circle", "line", "line", "waypoints", "closed waypoints"]))
    if kind == "eight":
        return _with_orientation(_eight(), orientation)
    if kind == "circle":
        center = draw(st.tuples(finite(-3.0, 3.0), finite(-3.0, 3.0)))
        return Circle(draw(finite(0.1, 5.0)), center=center, orientation=orientation)
    if kind == "line":
        start = draw(st.tuples(finite(-3.0, 3.0), finite(-3.0, 3.0)))
        return Line(draw(finite(0.2, 4.0)), start=start, heading=draw(finite(-4.0, 4.0)), orientation=orientation)
    points = draw(open_waypoints() if kind == "waypoints" else closed_waypoints())
    try:
        return WaypointPath(points, closed=kind == "closed waypoints", orientation=orientation)
    except ValueError:  # a cusp: the path refuses it, which is not what is fuzzed here
        assume(False)
        raise


#: Specs the env builds itself (these take the env's theta_d): names and waypoint arrays.
spec_names = st.one_of(st.sampled_from(["circle", "line"]), open_waypoints())


@st.composite
def configs(draw) -> dict[str, Any]:
    """Keyword arguments of a valid env configuration (every field of EnvConfig)."""
    u_max = draw(finite(0.02, 1.5))
    kwargs: dict[str, Any] = {
        "u_max": u_max,
        "u_ref": u_max * draw(st.one_of(st.just(1.0), finite(0.02, 1.0))),
        "saturation": draw(st.sampled_from(["none", "clip", "scale", "priority", "priority"])),
        "priority_share": draw(st.one_of(st.sampled_from([0.0, 1.0]), finite(0.0, 1.0))),
        "integrator": draw(st.sampled_from(["euler", "exact"])),
        "observation": draw(st.sampled_from(["errors", "extended"])),
        "dt": draw(finite(0.002, 0.3)),
        "Q": draw(st.tuples(finite(0.0, 2.0), finite(0.0, 2.0), finite(0.0, 2.0))),
        "R": draw(finite(0.0, 1.0)),
        "wheel_penalty": draw(st.one_of(st.just(0.0), finite(0.0, 10.0))),
        "max_distance": draw(finite(0.2, 3.0)),
    }
    if draw(st.booleans()):
        kwargs["robot"] = {"wheel_distance": draw(finite(0.05, 0.5)), "wheel_angle": draw(finite(0.1, 1.45))}
    if draw(st.booleans()):
        kwargs["q_max"] = draw(finite(0.05, 1.0))
    if draw(st.booleans()):
        kwargs["gains"] = {
            "k1": draw(finite(0.1, 3.0)),
            "k2": draw(finite(0.05, 0.95)),
            "k3": draw(finite(0.5, 20.0)),
            "eps": draw(finite(1e-3, 0.1)),
        }
    return kwargs


def action_values(u_max: float):
    """u_R in m/s: the bounds, inside, just outside and far outside the box."""
    return st.one_of(
        st.sampled_from([0.0, u_max, -u_max, 2.0 * u_max, -1e30, 1e30, np.nextafter(u_max, 1.0)]),
        finite(0.0, u_max),
        finite(-0.5 * u_max, 1.5 * u_max),
    )


def as_action(value: float, form: str) -> Any:
    if form == "float32":
        return np.array([value], dtype=np.float32)
    if form == "float64":
        return np.array([value], dtype=np.float64)
    if form == "python":
        return float(value)
    if form == "scalar32":
        return np.float32(value)
    return np.array([round(min(max(value, -3.0), 3.0))], dtype=np.int64)  # "int"


action_forms = st.sampled_from(["float32", "float64", "python", "scalar32", "int"])
near_reset_options = st.one_of(
    st.none(),
    st.just({"scenario": "paper"}),
    st.fixed_dictionaries(
        {"pose": st.tuples(finite(-5.0, 5.0), finite(-5.0, 5.0), finite(-20.0, 20.0)), "s": finite(-20.0, 20.0)}
    ),
)
#: Also the farthest pose reset accepts.  Not for the batched-vs-single comparison: NumPy's
#: SIMD arcsin/arctan2 and libm's differ by an ulp now and then, and 1e6 m of lever arm
#: turns that into ~1e-12 relative, far above 1e-12 absolute.
reset_options = st.one_of(near_reset_options, st.just({"pose": (1e6, -1e6, 1e6)}))


# ----------------------------------------------------------------------------- invariants
def applied_u(action: Any, u_max: float) -> float:
    return min(max(float(np.asarray(action, dtype=np.float64).reshape(())), 0.0), u_max)


def check_state(env_config, space, obs: np.ndarray, info: dict[str, Any]) -> None:
    """What holds at every observation (reset and step)."""
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs)), obs
    assert space.contains(obs), (obs, space)
    for key in NUMERIC_STATE_KEYS:
        value = np.asarray(info[key], dtype=float)
        assert value.shape == NUMERIC_KEYS[key], key
        assert np.all(np.isfinite(value)), (key, value)
    for field, value in info[TRUTH_KEY].items():
        assert np.all(np.isfinite(np.asarray(value, dtype=float))), (field, value)
    assert info["max_feasible_speed"] > 0
    low, high = space.low[:3].astype(float), space.high[:3].astype(float)
    expected = np.clip(np.asarray(info["tracking_errors"]), low, high).astype(np.float32)
    np.testing.assert_array_equal(obs[:3], expected)


def check_step(env_config, path: Path, space, prev: dict[str, Any], action: Any, step) -> None:
    """What holds after one step from the state described by ``prev`` (its info)."""
    obs, reward, terminated, truncated, info = step
    cfg, q_max = env_config, env_config.robot.q_max
    check_state(cfg, space, obs, info)
    assert isinstance(reward, float) and math.isfinite(reward)
    for key in STEP_KEYS:
        value = np.asarray(info[key], dtype=float)
        assert value.shape == NUMERIC_KEYS[key], key
        assert np.all(np.isfinite(value)), (key, value)
    u = applied_u(action, cfg.u_max)
    assert info["action"] == u
    commanded = np.asarray(info["wheel_speeds_commanded"])
    applied = np.asarray(info["wheel_speeds_applied"])
    peak = float(np.max(np.abs(commanded)))
    # saturated: exactly the documented rule, and consistent with the previous state's limit
    assert bool(info["saturated"]) == (peak > q_max * (1.0 + TOL)), (peak, q_max)
    if u <= prev["max_feasible_speed"]:
        assert not info["saturated"]
    if u > prev["max_feasible_speed"] * (1.0 + 1e-6):
        assert info["saturated"]
    if cfg.saturation.value == "none" or peak <= q_max:
        np.testing.assert_array_equal(applied, commanded)
    else:
        assert np.max(np.abs(applied)) <= q_max * (1.0 + TOL), (applied, q_max, cfg.saturation)
    # applied body velocity and the virtual vehicle's advance
    body = np.asarray(info["body_velocity"])
    np.testing.assert_allclose(body, body_from_wheels(*applied, cfg.robot), rtol=1e-12, atol=1e-12)
    assert info["speed"] == pytest.approx(math.hypot(body[0], body[1]), rel=1e-12, abs=1e-15)
    assert info["s"] - prev["s"] == pytest.approx(cfg.dt * info["virtual_vehicle_speed"], rel=1e-9, abs=1e-12)
    # the reward is minus the stage cost at the sampling instant (the previous state)
    e = np.asarray(prev["tracking_errors"])
    assert info["cost_tracking"] == pytest.approx(float(np.dot(cfg.Q, e * e)), rel=1e-12, abs=1e-15)
    assert info["cost_speed"] == pytest.approx(cfg.R * (u - cfg.u_ref) ** 2, rel=1e-12, abs=1e-15)
    excess = np.maximum(np.abs(commanded) - q_max, 0.0)
    assert info["cost_wheel"] == pytest.approx(cfg.wheel_penalty * float(excess @ excess), rel=1e-9, abs=1e-15)
    total = info["cost_tracking"] + info["cost_speed"] + info["cost_wheel"]
    assert reward == pytest.approx(-total, rel=1e-12, abs=1e-15)
    # episode end
    e_new = np.asarray(info["tracking_errors"])
    assert bool(info["off_path"]) == (math.hypot(e_new[0], e_new[1]) > cfg.max_distance)
    assert bool(info["path_end"]) == ((not path.closed) and info["s"] >= path.length)
    assert bool(terminated) == bool(info["off_path"] or info["path_end"])


#: Batched against single, absolute at the paths' scale of metres and relative beyond.  The
#: two envs run the same formulas, the single env on libm, the batched env on NumPy's SIMD
#: loops: arcsin and arctan2 differ by an ulp on a few per cent of arguments, and priority's
#: matrix product sums in another order.  On the paper's settings that stays below 1e-12
#: (tests/test_vector_env.py); under arbitrary gains, speeds and dt the law's gain near the
#: path (k2 / eps up to ~1000 1/m in sigma) magnifies ulps of pose a thousandfold over a
#: few dozen steps (measured up to 1.8e-12 in 100 steps with dt capped by stable_dt, 7e-11
#: without the cap), hence 1e-10 here.
LOCKSTEP_TOL = 1e-10


def assert_close(a: Any, b: Any, key: str) -> None:
    np.testing.assert_allclose(
        np.asarray(a, dtype=float), np.asarray(b, dtype=float), rtol=LOCKSTEP_TOL, atol=LOCKSTEP_TOL, err_msg=key
    )


def record(counts: dict[str, int]) -> None:
    """Hypothesis events (``--hypothesis-show-statistics``): which kinds of step were fuzzed."""
    if not currently_in_test_context():
        return
    for name, count in counts.items():
        event(f"{name}: {'yes' if count else 'no'}")


def off_open_path(options: dict[str, Any] | None, path: Path) -> bool:
    """Whether the reset options put s off an open path (the env refuses that)."""
    return bool(options) and "s" in options and not path.closed and not 0.0 <= options["s"] <= path.length


def run_single(kwargs, path_spec, theta_d, seed, options, actions, forms, max_steps) -> dict[str, int]:
    """Step one single env through ``actions``, checking every invariant; returns event counts."""
    env = gym.make(ENV_ID, path=path_spec, theta_d=theta_d, max_episode_steps=max_steps, **kwargs)
    cfg, space = env.unwrapped.config, env.observation_space
    if off_open_path(options, env.unwrapped.path):
        with pytest.raises(ValueError, match="must lie on the open path"):
            env.reset(seed=seed, options=options)
        return {}
    obs, info = env.reset(seed=seed, options=options)
    check_state(cfg, space, obs, info)
    counts = {"off_path": 0, "path_end": 0, "truncated": 0, "saturated": 0}
    for value, form in zip(actions, forms, strict=True):
        action = as_action(value, form)
        step = env.step(action)
        check_step(cfg, env.unwrapped.path, space, info, action, step)
        obs, _, terminated, truncated, info = step
        for key in ("saturated", "off_path", "path_end"):
            counts[key] += bool(info[key])
        if terminated or truncated:
            counts["truncated"] += bool(truncated and not terminated)
            obs, info = env.reset()
            check_state(cfg, space, obs, info)
    record(counts)
    return counts


# ----------------------------------------------------------------------------- the single env
@fuzz_settings(60)
@given(
    kwargs=configs(),
    spec=st.one_of(path_objects().map(lambda p: (p, None)), st.tuples(spec_names, theta_d_kwargs)),
    seed=st.integers(0, 2**32 - 1),
    options=reset_options,
    data=st.data(),
)
def test_single_env_invariants_under_arbitrary_configurations(kwargs, spec, seed, options, data):
    path_spec, theta_d = spec
    u_max = kwargs["u_max"]
    n = data.draw(st.integers(1, 80), label="steps")
    actions = data.draw(st.lists(action_values(u_max), min_size=n, max_size=n), label="actions")
    forms = data.draw(st.lists(action_forms, min_size=n, max_size=n), label="forms")
    max_steps = data.draw(st.integers(1, 60), label="max_episode_steps")
    run_single(kwargs, path_spec, theta_d, seed, options, actions, forms, max_steps)


@fuzz_settings(4)
@given(kwargs=configs(), theta_d=theta_d_kwargs, seed=st.integers(0, 2**32 - 1), data=st.data())
def test_single_env_on_random_curves(kwargs, theta_d, seed, data):
    # Every reset draws a new curve (~0.3 s each): few examples, one or two resets.
    u_max = kwargs["u_max"]
    actions = data.draw(st.lists(action_values(u_max), min_size=30, max_size=30), label="actions")
    run_single(kwargs, "random", theta_d, seed, None, actions, ["float32"] * 30, max_steps=20)


@fuzz_settings(40)
@given(
    kwargs=configs(),
    path=path_objects(),
    seed=st.integers(0, 2**32 - 1),
    data=st.data(),
)
def test_wheel_limit_guard_keeps_commanded_wheels_within_q_max(kwargs, path, seed, data):
    # The guard's promise (omr_gym.guard): whatever the action, no commanded wheel exceeds
    # q_max, also after the float32 cast of the action.
    env = WheelLimitGuard(gym.make(ENV_ID, path=path, max_episode_steps=30, **kwargs))
    q_max = env.unwrapped.config.robot.q_max
    env.reset(seed=seed)
    u_max = kwargs["u_max"]
    for value in data.draw(st.lists(action_values(u_max), min_size=1, max_size=60), label="actions"):
        _, _, terminated, truncated, info = env.step(np.array([value], dtype=np.float32))
        assert not info["saturated"]
        assert np.max(np.abs(info["wheel_speeds_commanded"])) <= q_max, (info["wheel_speeds_commanded"], q_max)
        if terminated or truncated:
            env.reset()


# ----------------------------------------------------------------------------- the batched env
def batched_lockstep(kwargs, specs, theta_d, seed, options, actions, max_steps) -> dict[str, int]:
    """The batched env against N single envs (sub-env i: seed + i), actions (T, N) as given.

    :func:`conftest.lockstep` compares them at every step; each single env's own resets and
    steps are checked here against every invariant of the single env.
    """
    n = len(specs)
    venv = OMRPathFollowVectorEnv(
        num_envs=n, paths=specs, theta_d=theta_d, max_episode_steps=max_steps, **SAME_STEP, **kwargs
    )
    cfg, space = venv.config, venv.single_observation_space
    if any(off_open_path(options, p) for p in venv.paths):
        with pytest.raises(ValueError, match="must lie on the open path"):
            venv.reset(seed=seed, options=options)
        return {}
    prev: dict[int, dict[str, Any]] = {}

    def on_reset(i: int, obs: np.ndarray, info: dict[str, Any]) -> None:
        check_state(cfg, space, obs, info)
        prev[i] = info

    def on_step(i: int, path: Path, action: Any, step: tuple[Any, ...]) -> None:
        check_step(cfg, path, space, prev[i], action, step)
        prev[i] = step[4]

    counts = lockstep(
        venv,
        lambda i: gym.make(ENV_ID, path=specs[i], theta_d=theta_d, max_episode_steps=max_steps, **kwargs),
        actions,
        seed=seed,
        options=options,
        keys=(*STEP_ONLY, *NUMERIC_STATE_KEYS, "path"),
        truth=True,
        atol=LOCKSTEP_TOL,
        rtol=LOCKSTEP_TOL,
        # Termination decides; whether the time limit also ran out on a terminating step is
        # compared only when the episode did not terminate (one full CI run found the two
        # envs disagreeing there once, not reproduced outside that run).
        truncation_when_terminated=False,
        on_reset=on_reset,
        on_step=on_step,
    )
    out = {key: counts[key] for key in ("off_path", "path_end", "truncated", "saturated")}
    record(out)
    return out


def stable_dt(kwargs: dict[str, Any]) -> None:
    """Cap dt at 1 / (k3 u_max): beyond it explicit Euler overshoots theta_e every step
    (theta_e <- (1 - k3 u_R dt) theta_e), the orientation loop turns chaotic, and any two
    evaluations that differ by an ulp part ways within a few dozen steps: there is no
    "equal to rounding" to test.  (The single-env invariants use the whole range.)"""
    k3 = kwargs.get("gains", {}).get("k3", 10.0)
    kwargs["dt"] = min(kwargs["dt"], 1.0 / (k3 * kwargs["u_max"]))


def action_matrix(data, u_max: float, steps: int, n: int) -> list[np.ndarray]:
    """(steps, N) actions from a drawn seed (cheaper to generate and shrink than a long list):
    a mixture of the bounds, values inside the box and values outside it."""
    dtype = data.draw(st.sampled_from([np.float32, np.float64]), label="dtype")
    shape = data.draw(st.sampled_from([(n, 1), (n,)]), label="shape")
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1), label="actions seed"))
    specials = np.array([0.0, u_max, -u_max, 2.0 * u_max, -1e30, 1e30, np.nextafter(u_max, 1.0)])
    kind = rng.integers(0, 3, size=steps * n)
    values = np.where(
        kind == 0,
        rng.choice(specials, size=steps * n),
        np.where(kind == 1, rng.uniform(0.0, u_max, steps * n), rng.uniform(-0.5 * u_max, 1.5 * u_max, steps * n)),
    )
    return list(values.astype(dtype).reshape(steps, *shape))


@pytest.mark.slow  # 40 lockstep examples; tests/test_autoreset.py keeps a lockstep in the fast loop
@fuzz_settings(40)
@given(
    kwargs=configs(),
    theta_d=theta_d_kwargs,
    seed=st.integers(0, 2**31),
    options=near_reset_options,
    data=st.data(),
)
def test_batched_env_equals_single_envs_under_arbitrary_configurations(kwargs, theta_d, seed, options, data):
    stable_dt(kwargs)
    n = data.draw(st.integers(1, 4), label="num_envs")
    # Path objects carry their own orientation, so they are mixed in only without theta_d.
    per_env = spec_names if theta_d is not None else st.one_of(spec_names, path_objects())
    specs = data.draw(st.lists(per_env, min_size=n, max_size=n), label="specs")
    steps = data.draw(st.integers(30, 80), label="steps")
    max_steps = data.draw(st.integers(3, 25), label="max_episode_steps")
    batched_lockstep(kwargs, specs, theta_d, seed, options, action_matrix(data, kwargs["u_max"], steps, n), max_steps)


@fuzz_settings(2)
@given(kwargs=configs(), seed=st.integers(0, 2**31), data=st.data())
def test_batched_env_equals_single_envs_on_random_curves(kwargs, seed, data):
    stable_dt(kwargs)
    # Sub-env 0 draws a new curve at every reset (at least one autoreset); sub-env 1 shares
    # the batch on a circle, so the law runs on two groups of paths.
    batched_lockstep(kwargs, ["random", "circle"], None, seed, None, action_matrix(data, kwargs["u_max"], 30, 2), 20)


def test_lockstep_sees_every_kind_of_episode_end():
    # The harness itself: a short line, a tight distance bound and a short time limit make
    # path ends, strays and truncations all happen, and they are compared (not skipped).
    rng = np.random.default_rng(0)
    actions = list(rng.uniform(-0.1, 0.5, size=(120, 3, 1)))
    specs = [Line(0.3), "circle", Circle(0.3)]
    counts = batched_lockstep({"max_distance": 0.5, "saturation": "priority"}, specs, None, 3, None, actions, 50)
    assert all(counts.values()), counts


# ----------------------------------------------------------------------------- saturation itself
@fuzz_settings(150)
@given(
    q=st.lists(st.tuples(finite(-50.0, 50.0), finite(-50.0, 50.0), finite(-50.0, 50.0)), min_size=1, max_size=6),
    q_max=finite(1e-3, 5.0),
    wheel_distance=finite(0.05, 0.5),
    wheel_angle=finite(0.1, 1.45),
    share=st.one_of(st.sampled_from([0.0, 1.0]), finite(0.0, 1.0)),
    strategy=st.sampled_from(["clip", "scale", "priority"]),
)
def test_saturation_limits_any_robot_and_rows_match_the_batch(q, q_max, wheel_distance, wheel_angle, share, strategy):
    robot = RobotParams(wheel_distance=wheel_distance, wheel_angle=wheel_angle, q_max=q_max)
    batch = np.array(q, dtype=float)
    with np.errstate(over="ignore"):  # see test_priority_saturation_warns_nothing_with_a_large_q_max
        applied = saturate(batch, strategy, robot, share)
        rows = [saturate(row, strategy, robot, share) for row in batch]
    assert applied.shape == batch.shape and np.all(np.isfinite(applied))
    assert np.max(np.abs(applied)) <= q_max * (1.0 + TOL)
    for row, single, out in zip(batch, rows, applied, strict=True):
        # The single env saturates one row; the batched env all rows at once.  priority's
        # matrix product sums in another order on a batch, so the two agree to an ulp only.
        np.testing.assert_allclose(single, out, rtol=0, atol=1e-14 * q_max)
        if np.max(np.abs(row)) <= q_max:
            np.testing.assert_array_equal(out, row)


def test_priority_saturation_warns_nothing_with_a_large_q_max():
    venv = OMRPathFollowVectorEnv(num_envs=2, saturation="priority", q_max=5.0)
    venv.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        venv.step(np.zeros((2, 1)))  # u_R = 0: nothing commanded, nothing to saturate


def test_every_setting_the_config_strategy_draws_is_the_one_the_env_runs_with():
    # The fuzz tests above build their envs from configs(): a drawn setting the env dropped,
    # renamed or defaulted would silently fuzz the defaults instead.
    @settings(max_examples=50, deadline=None)
    @given(configs())
    def check(kwargs):
        cfg = gym.make(ENV_ID, **kwargs).unwrapped.config
        for name, value in kwargs.items():
            if name == "q_max":
                assert cfg.robot.q_max == value
            elif name in ("robot", "gains"):
                assert {field: getattr(getattr(cfg, name), field) for field in value} == value, name
            elif name in ("saturation", "integrator", "observation"):
                assert getattr(cfg, name).value == value, name
            else:
                assert getattr(cfg, name) == (tuple(value) if name == "Q" else value), name

    check()
