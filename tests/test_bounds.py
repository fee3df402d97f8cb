"""Every number the env takes is bounded (docs/environment.md, "Ranges").

Inside the ranges of :data:`omr_gym.validation.RANGES` (their edges included) a short episode
of either env has finite observations inside the observation space, finite rewards and
finite info values; just outside each range the construction raises a one-line
``ValueError`` naming the setting and its range.  Booleans and complex numbers are refused
wherever a number is taken, and the reset options and waypoint files that used to leak
``TypeError`` or NumPy warnings get one-line messages.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from pathlib import Path as FsPath
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from harness.settings import EvaluationError, load_waypoints
from omr_gym import ENV_ID
from omr_gym.config import make_config
from omr_gym.control_law import ControlGains
from omr_gym.env import OMRPathFollowEnv
from omr_gym.info import INFO_KEYS, TRUTH_KEY
from omr_gym.path_spec import parse_path_spec
from omr_gym.paths import (
    Circle,
    ConstantOrientation,
    FigureEight,
    Line,
    StarCurve,
    TangentOrientation,
    WaypointPath,
    random_closed_curve,
)
from omr_gym.perturbation import Perturbation
from omr_gym.robot import RobotParams
from omr_gym.scenarios import SCENARIOS, check_reset_options
from omr_gym.validation import RANGES, Range
from omr_gym.vector_env import OMRPathFollowVectorEnv

#: Numeric info keys (the reset's Path object and the truth's dict aside), checked finite.
NUMERIC_KEYS = tuple(k.name for k in INFO_KEYS if k.name not in ("path", TRUTH_KEY))
#: Four waypoints well inside every range.
POINTS = [[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6]]


def edges(r: Range) -> tuple[float, float]:
    """The smallest and the largest value inside the range."""
    if r.integer:
        return r.low, r.high
    low = float(np.nextafter(r.low, math.inf)) if r.low_open else r.low
    high = float(np.nextafter(r.high, -math.inf)) if r.high_open else r.high
    return low, high


def outside(r: Range) -> tuple[float, float]:
    """The values just below and just above the range."""
    if r.integer:
        return r.low - 1, r.high + 1
    low = r.low if r.low_open else float(np.nextafter(r.low, -math.inf))
    high = r.high if r.high_open else float(np.nextafter(r.high, math.inf))
    return low, high


# ----------------------------------------------------------------------------- inside: finite
def inside(key: str) -> st.SearchStrategy[Any]:
    """Values of ``RANGES[key]``: its two edges half the time, anything between the other half."""
    r = RANGES[key]
    low, high = edges(r)
    if r.integer:
        return st.integers(int(low), int(high))
    return st.one_of(st.sampled_from([low, high]), st.floats(low, high))


@st.composite
def settings_in_range(draw: Any) -> dict[str, Any]:
    """Env keyword arguments, every number inside its range (u_ref <= u_max)."""
    u_max = draw(inside("u_max"))
    kwargs: dict[str, Any] = {
        "u_max": u_max,
        "u_ref": min(draw(inside("u_ref")), u_max),  # both in range, so is the smaller
        "dt": draw(inside("dt")),
        "Q": (draw(inside("Q")), draw(inside("Q")), draw(inside("Q"))),
        "R": draw(inside("R")),
        "wheel_penalty": draw(inside("wheel_penalty")),
        "max_distance": draw(inside("max_distance")),
        "priority_share": draw(inside("priority_share")),
        "q_max": draw(inside("robot.q_max")),
        "robot": {name: draw(inside(f"robot.{name}")) for name in ("wheel_distance", "wheel_angle")},
        "gains": {name: draw(inside(f"gains.{name}")) for name in ("k1", "k2", "k3", "eps")},
        "saturation": draw(st.sampled_from(["none", "clip", "scale", "priority"])),
        "integrator": draw(st.sampled_from(["euler", "exact"])),
        "observation": draw(st.sampled_from(["errors", "extended", "extended+history"])),
        "action_scale": draw(st.sampled_from(["physical", "unit"])),
    }
    if draw(st.booleans()):
        names = ("delay_steps", "motor_time_constant", "slip", "battery_sag", "geometry_error")
        kwargs["perturbation"] = {name: draw(inside(f"perturbation.{name}")) for name in names}
        for name in ("position_noise", "heading_noise"):
            kwargs["perturbation"][name] = draw(inside(f"perturbation.{name}"))
    return kwargs


@st.composite
def paths_in_range(draw: Any) -> tuple[Any, Any]:
    """(path, theta_d): sized specs, waypoints and Path objects at the edges of their ranges."""
    size, point, angle = inside("path size"), inside("path coordinate"), inside("path angle")
    kind = draw(st.sampled_from(["circle", "line", "waypoints", "circle object", "line object", "random", "eight"]))
    theta_d = draw(st.sampled_from([None, "tangent", "angle"]))
    if theta_d == "angle":
        theta_d = draw(angle)
    if kind in ("circle", "line"):
        return f"{kind}:{draw(size)!r}", theta_d
    if kind == "waypoints":
        # distinct x in the coordinate range, any y in it: four to six points
        xs = sorted(set(draw(st.lists(point, min_size=4, max_size=6))))
        assume(len(xs) >= 4)
        return [[x, draw(point)] for x in xs], theta_d
    orientation = draw(
        st.sampled_from([None, ConstantOrientation(edges(RANGES["path angle"])[1]), TangentOrientation()])
    )
    if kind == "circle object":
        return Circle(draw(size), center=(draw(point), draw(point)), orientation=orientation), None
    if kind == "line object":
        return Line(draw(size), start=(draw(point), draw(point)), heading=draw(angle), orientation=orientation), None
    return kind, theta_d  # "random" draws a new curve at each reset; "eight" is the paper's


def reset_options_in_range(closed: bool) -> st.SearchStrategy[dict[str, Any] | None]:
    pose = st.tuples(inside("reset pose x, y"), inside("reset pose x, y"), inside("reset pose theta"))
    errors = st.tuples(inside("reset errors x_e, y_e"), inside("reset errors x_e, y_e"), inside("reset errors theta_e"))
    options: list[st.SearchStrategy[Any]] = [
        st.none(),
        st.just({"scenario": "paper"}),
        st.fixed_dictionaries({"pose": pose}),
        st.fixed_dictionaries({"errors": errors}),
    ]
    if closed:  # an open path takes s in [0, L] only
        options.append(st.fixed_dictionaries({"pose": pose, "s": inside("reset s")}))
    return st.one_of(*options)


def actions_for(kwargs: dict[str, Any], data: Any, steps: int) -> list[float]:
    """Actions across the box, at its edges and beyond them, in the env's action scale."""
    top = 1.0 if kwargs["action_scale"] == "unit" else kwargs["u_max"]
    bottom = -1.0 if kwargs["action_scale"] == "unit" else 0.0
    values = st.one_of(st.sampled_from([bottom, top, 2.0 * top, bottom - top, -1e30, 1e30]), st.floats(bottom, top))
    return data.draw(st.lists(values, min_size=steps, max_size=steps), label="actions")


def check_finite_info(info: dict[str, Any]) -> None:
    for key in NUMERIC_KEYS:
        if key in info:
            assert np.all(np.isfinite(np.asarray(info[key], dtype=float))), (key, info[key])
    for field, value in info[TRUTH_KEY].items():
        assert np.all(np.isfinite(np.asarray(value, dtype=float))), (field, value)


def run_single(env, options, actions) -> None:
    env = gym.wrappers.TimeLimit(env, 60)
    space = env.observation_space
    obs, info = env.reset(seed=0, options=options)
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs)) and space.contains(obs), obs
    check_finite_info(info)
    for value in actions:
        obs, reward, terminated, truncated, info = env.step(np.array([value], np.float32))
        assert np.all(np.isfinite(obs)) and space.contains(obs), (obs, space)
        assert isinstance(reward, float) and math.isfinite(reward), reward
        check_finite_info(info)
        if terminated or truncated:
            obs, info = env.reset()
            assert np.all(np.isfinite(obs)) and space.contains(obs), obs


def run_batched(kwargs, path, theta_d, options, actions) -> None:
    venv = OMRPathFollowVectorEnv(num_envs=2, path=path, theta_d=theta_d, max_episode_steps=60, **kwargs)
    space = venv.single_observation_space
    obs, infos = venv.reset(seed=0, options=options)
    assert np.all(np.isfinite(obs)) and all(space.contains(row) for row in obs), obs
    check_finite_info(infos)
    for a, b in zip(actions, actions[::-1], strict=True):  # sub-env 1 gets the actions in reverse
        obs, rewards, _, _, infos = venv.step(np.array([[a], [b]], np.float32))
        assert np.all(np.isfinite(obs)) and all(space.contains(row) for row in obs), obs
        assert np.all(np.isfinite(rewards)), rewards
        check_finite_info(infos)


@pytest.mark.filterwarnings("error::RuntimeWarning")  # no overflow, not even one that a clip or a min absorbs
@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kwargs=settings_in_range(), spec=paths_in_range(), data=st.data())
def test_inside_the_ranges_every_step_of_both_envs_is_finite(kwargs, spec, data):
    path, theta_d = spec
    try:
        single = OMRPathFollowEnv(path=path, theta_d=theta_d, **kwargs)
    except ValueError as error:  # waypoints a spline cannot follow: the path's shape refuses them, not a range
        assume(not any(why in str(error) for why in ("cusp", "polyline", "FITPACK")))
        raise
    options = data.draw(reset_options_in_range(single.path.closed), label="options")
    steps = data.draw(st.integers(50, 120), label="steps")
    actions = actions_for(kwargs, data, steps)
    run_single(single, options, actions)
    if path == "eight":  # the batched env shares the single env's eight (~0.3 s to build), orientation and all
        path, theta_d = single.path, None
    run_batched(kwargs, path, theta_d, options, actions)


# ----------------------------------------------------------------------------- outside: one line
def _env(**kwargs: Any) -> Any:
    return gym.make(ENV_ID, **kwargs)


def _reset(**options: Any) -> Any:
    return check_reset_options(options)


def _perturbation(name: str) -> list[tuple[str, Callable[[Any], Any]]]:
    return [
        (f"Perturbation.{name}", lambda v: Perturbation(**{name: v})),
        (f"Perturbation.{name}", lambda v: make_config(perturbation={name: v})),
    ]


def _robot(name: str) -> list[tuple[str, Callable[[Any], Any]]]:
    return [
        (f"RobotParams.{name}", lambda v: RobotParams(**{name: v})),
        (f"RobotParams.{name}", lambda v: _env(robot={name: v})),
    ]


def _gain(name: str) -> list[tuple[str, Callable[[Any], Any]]]:
    return [
        (f"ControlGains.{name}", lambda v: ControlGains(**{name: v})),
        (f"ControlGains.{name}", lambda v: make_config(gains={name: v})),
    ]


def _setting(name: str) -> list[tuple[str, Callable[[Any], Any]]]:
    return [(name, lambda v: make_config(**{name: v})), (name, lambda v: OMRPathFollowVectorEnv(**{name: v}))]


#: For every range: (the name its message gives, a construction that takes the value).
CONSTRUCTIONS: dict[str, list[tuple[str, Callable[[Any], Any]]]] = {
    "u_max": [
        ("u_max", lambda v: make_config(u_max=v, u_ref=RANGES["u_ref"].low)),
        ("u_max", lambda v: _env(u_max=v, u_ref=1e-4)),
    ],
    "u_ref": [("u_ref", lambda v: make_config(u_ref=v, u_max=RANGES["u_max"].high))],
    "dt": _setting("dt"),
    "Q": [("Q", lambda v: make_config(Q=(0.1, v, 0.1))), ("Q", lambda v: _env(Q=[v, 1.0, 0.1]))],
    "R": _setting("R"),
    "wheel_penalty": _setting("wheel_penalty"),
    "max_distance": _setting("max_distance"),
    "priority_share": _setting("priority_share"),
    "perturbation_scale": _setting("perturbation_scale"),
    "robot.q_max": [("q_max", lambda v: make_config(q_max=v)), *_robot("q_max")],
    "robot.wheel_distance": _robot("wheel_distance"),
    "robot.wheel_angle": _robot("wheel_angle"),
    "gains.k1": _gain("k1"),
    "gains.k2": _gain("k2"),
    "gains.k3": _gain("k3"),
    "gains.eps": _gain("eps"),
    "perturbation.delay_steps": _perturbation("delay_steps"),
    "perturbation.motor_time_constant": _perturbation("motor_time_constant"),
    "perturbation.slip": _perturbation("slip"),
    "perturbation.battery_sag": _perturbation("battery_sag"),
    "perturbation.geometry_error": _perturbation("geometry_error"),
    "perturbation.position_noise": _perturbation("position_noise"),
    "perturbation.heading_noise": _perturbation("heading_noise"),
    "path size": [
        ("Circle radius", Circle),
        ("Line length", Line),
        ("FigureEight a", lambda v: FigureEight(a=v, b=v)),
        ("StarCurve radius", lambda v: StarCurve(v, [0.1], [0.1])),
        ("the size in path 'circle:", lambda v: parse_path_spec(f"circle:{v!r}")),
        ("the size in path 'line:", lambda v: _env(path=f"line:{v!r}")),
        ("radius_range low", lambda v: random_closed_curve(0, radius_range=(v, v), max_curvature=10.0 / v)),
    ],
    "random-curve roughness": [("roughness", lambda v: random_closed_curve(0, roughness=v))],
    "eight a / b": [("FigureEight a / b", lambda v: FigureEight(a=v, b=1.0))],
    "path coordinate": [
        ("waypoints", lambda v: WaypointPath([*POINTS, [4.0, v]])),
        ("waypoints", lambda v: parse_path_spec([[v, 0.0], *POINTS])),
        ("waypoints", lambda v: _env(path=[*POINTS, [v, 1.0]])),
        ("Circle center", lambda v: Circle(1.0, center=(v, 0.0))),
        ("Line start", lambda v: Line(1.0, start=(0.0, v))),
        ("StarCurve center", lambda v: StarCurve(1.0, [0.1], [0.1], center=(v, v))),
    ],
    "path angle": [
        ("theta_d", ConstantOrientation),
        ("theta_d", lambda v: _env(path="circle", theta_d=v)),
        ("TangentOrientation offset", TangentOrientation),
        ("Line heading", lambda v: Line(heading=v)),
    ],
    "waypoint smoothing": [("smoothing", lambda v: WaypointPath(POINTS, smoothing=v))],
    "reset pose x, y": [
        ("options['pose']", lambda v: _reset(pose=(v, 0.0, 0.0))),
        ("options['pose']", lambda v: _env(path="circle").reset(options={"pose": (0.0, v, 0.0)})),
    ],
    "reset pose theta": [("options['pose']", lambda v: _reset(pose=(0.0, 0.0, v)))],
    "reset s": [
        ("options['s']", lambda v: _reset(s=v)),
        ("options['s']", lambda v: OMRPathFollowVectorEnv().reset(options={"s": v})),
    ],
    "reset errors x_e, y_e": [
        ("options['errors']", lambda v: _reset(errors=(v, 0.0, 0.0))),
        ("options['errors']", lambda v: OMRPathFollowVectorEnv().reset(options={"errors": (0.0, v, 0.0)})),
    ],
    "reset errors theta_e": [("options['errors']", lambda v: _env().reset(options={"errors": (0.0, 0.0, v)}))],
}

OUTSIDE = [
    pytest.param(key, name, build, value, id=f"{key}-{name}-{side}")
    for key, cases in CONSTRUCTIONS.items()
    for name, build in cases
    for side, value in zip(("below", "above"), outside(RANGES[key]), strict=True)
]


def test_every_range_is_tested():
    assert set(CONSTRUCTIONS) == set(RANGES)


@pytest.mark.parametrize(("key", "name", "build", "value"), OUTSIDE)
def test_just_outside_a_range_the_construction_names_the_setting_and_the_range(key, name, build, value):
    with pytest.raises(ValueError) as caught:
        build(value)
    message = str(caught.value)
    assert name in message and RANGES[key].interval in message and "\n" not in message, message


INSIDE = [
    pytest.param(key, build, value, id=f"{key}-{name}-{side}")
    for key, cases in CONSTRUCTIONS.items()
    for name, build in cases
    for side, value in zip(("low", "high"), edges(RANGES[key]), strict=True)
]


@pytest.mark.parametrize(("key", "build", "value"), INSIDE)
def test_at_the_edges_of_a_range_the_construction_accepts_the_value(key, build, value):
    if key == "eight a / b":  # the map at a / b = 0.25 and 25 takes seconds: its own test below
        return
    build(value)


@pytest.mark.slow  # two figure-eights at the edges of a / b: a second or more each on 2 cores
def test_the_figure_eight_resolves_its_arc_length_map_at_the_edges_of_its_aspect_ratio():
    for ratio in edges(RANGES["eight a / b"]):
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # "t(s) is not resolved" would fail here
            eight = FigureEight(a=ratio, b=1.0)
        # parameterised by arc length: the path moves 1 m per metre of s, everywhere
        s, h = np.linspace(0.0, eight.length, 1001), 1e-5
        speed = np.linalg.norm(eight.position(s + h) - eight.position(s - h), axis=1) / (2.0 * h)
        np.testing.assert_allclose(speed, 1.0, atol=1e-6, err_msg=str(ratio))  # 1e-9 at the paper's 1.5


# ----------------------------------------------------------------------------- booleans, complex numbers
BAD_NUMBERS = [True, np.True_, 1 + 0j, np.complex128(0.5)]
NUMBER_TAKERS: list[tuple[str, Callable[[Any], Any]]] = [
    *((name, lambda v, name=name: make_config(**{name: v})) for name in ("u_ref", "u_max", "dt", "R", "max_distance")),
    *((name, lambda v, name=name: make_config(**{name: v})) for name in ("wheel_penalty", "priority_share")),
    ("perturbation_scale", lambda v: make_config(perturbation_scale=v)),
    ("q_max", lambda v: make_config(q_max=v)),
    ("Q", lambda v: make_config(Q=(0.1, v, 0.1))),
    ("robot", lambda v: make_config(robot={"wheel_distance": v})),
    ("gains", lambda v: make_config(gains={"k3": v})),
    ("perturbation", lambda v: make_config(perturbation={"position_noise": v})),
    ("perturbation delay", lambda v: Perturbation(delay_steps=v)),
    ("theta_d", lambda v: _env(path="circle", theta_d=v)),
    ("Circle", Circle),
    ("Circle center", lambda v: Circle(1.0, center=(v, 0.0))),
    ("Line", Line),
    ("Line start", lambda v: Line(1.0, start=(0.0, v))),
    ("Line heading", lambda v: Line(heading=v)),
    ("FigureEight", lambda v: FigureEight(b=v)),
    ("StarCurve", lambda v: StarCurve(v, [0.1], [0.1])),
    ("StarCurve coefficients", lambda v: StarCurve(1.0, [v], [0.1])),
    ("orientation", ConstantOrientation),
    ("tangent offset", TangentOrientation),
    ("random curve", lambda v: random_closed_curve(0, roughness=v)),
    ("waypoints (list)", lambda v: WaypointPath([*POINTS, [4.0, v]])),
    ("waypoints (grammar)", lambda v: parse_path_spec([*POINTS, [v, 1.0]])),
    ("waypoints (env)", lambda v: _env(path=[[v, 0.0], *POINTS])),
    ("waypoints (array)", lambda v: parse_path_spec(np.array([*POINTS, [4.0, 0.0]], dtype=type(v)))),
    ("smoothing", lambda v: WaypointPath(POINTS, smoothing=v)),
    ("reset pose", lambda v: _env().reset(options={"pose": (0.0, v, 0.0)})),
    ("reset pose theta", lambda v: _reset(pose=(0.0, 0.0, v))),
    ("reset s", lambda v: _env().reset(options={"s": v})),
    ("reset errors", lambda v: _env().reset(options={"errors": (0.0, v, 0.0)})),
    ("batched reset pose", lambda v: OMRPathFollowVectorEnv(num_envs=2).reset(options={"pose": [v, 0.0, 0.0]})),
    ("action", lambda v: _stepped().step(v)),
    ("action array", lambda v: _stepped().step(np.array([v]))),
    ("batched actions", lambda v: _stepped_batch().step(np.array([v, v]))),
]


def _stepped() -> Any:
    env = _env()
    env.reset(seed=0)
    return env


def _stepped_batch() -> Any:
    venv = OMRPathFollowVectorEnv(num_envs=2)
    venv.reset(seed=0)
    return venv


@pytest.mark.parametrize("value", BAD_NUMBERS, ids=repr)
@pytest.mark.parametrize(("where", "build"), NUMBER_TAKERS, ids=[w for w, _ in NUMBER_TAKERS])
def test_booleans_and_complex_numbers_are_refused_wherever_a_number_is_taken(where, build, value):
    with warnings.catch_warnings():
        warnings.simplefilter("error", np.exceptions.ComplexWarning)  # never a silent cast to real
        with pytest.raises(ValueError) as caught:
            build(value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("spacing", [1e-4, 1e-9, 1e-200])
def test_waypoints_spanning_less_than_the_smallest_path_size_are_refused_in_one_line(spacing):
    points = np.array(POINTS) * spacing  # a polyline of about 4 spacing m
    with pytest.raises(ValueError, match=r"waypoints must span a polyline of at least 0\.001 m") as caught:
        WaypointPath(points)
    assert RANGES["path size"].interval in str(caught.value) and "\n" not in str(caught.value)
    WaypointPath(np.array(POINTS) * 1e-3)  # 4.7 mm: accepted


def test_waypoints_that_nearly_coincide_get_a_one_line_message_not_fitpacks():
    with pytest.raises(ValueError, match="waypoints: FITPACK cannot fit a spline") as caught:
        WaypointPath([[0.0, 0.0], [1e-200, 0.0], *POINTS[1:], [4.0, 0.6]])
    assert "\n" not in str(caught.value)


def test_a_boolean_waypoint_array_is_refused_and_an_integer_one_accepted():
    with pytest.raises(ValueError, match="no booleans"):
        parse_path_spec(np.ones((5, 2), dtype=bool))
    assert parse_path_spec(np.array(POINTS, dtype=np.int64) * 2).waypoints.dtype == np.float64


# ----------------------------------------------------------------------------- messages
@pytest.mark.parametrize("scenario", [["paper"], ("paper",), {"paper": 1}, 3, b"paper"], ids=repr)
def test_a_scenario_that_is_not_a_string_is_refused_listing_the_valid_ones(scenario):
    for env in (_env(), OMRPathFollowVectorEnv(num_envs=2)):
        with pytest.raises(ValueError) as caught:
            env.reset(options={"scenario": scenario})
        message = str(caught.value)
        assert f"valid choices: {[*SCENARIOS, 'random']}" in message and "a scenario is a str" in message, message
        assert "\n" not in message


@pytest.mark.parametrize(
    "mask",
    [
        ["no", "", "x"],
        [2, 0, 1],
        [0.5, 1.0, 0.0],
        [None, True, False],
        "TTT",
        [[True, False, True]],
        [True, False],
        True,
    ],
    ids=repr,
)
def test_a_reset_mask_that_is_not_n_booleans_is_refused(mask):
    venv = OMRPathFollowVectorEnv(num_envs=3)
    venv.reset(seed=0)
    before = venv.state.copy()
    with pytest.raises(ValueError, match=r"options\['reset_mask'\] must") as caught:
        venv.reset(options={"reset_mask": mask})
    assert "\n" not in str(caught.value)
    np.testing.assert_array_equal(venv.state, before)  # nothing was reset


@pytest.mark.parametrize(
    "mask",
    [
        np.array([False, True, False]),
        [False, True, False],
        [np.False_, True, np.False_],
        [0, 1, 0],
        np.array([0, 1, 0]),
    ],
    ids=repr,
)
def test_a_reset_mask_of_booleans_or_zeros_and_ones_resets_the_masked_sub_envs(mask):
    venv = OMRPathFollowVectorEnv(num_envs=3)
    venv.reset(seed=0)
    venv.step(np.full(3, 0.2))
    before = venv.state.copy()
    _, infos = venv.reset(seed=5, options={"reset_mask": mask})
    np.testing.assert_array_equal(infos["_s"], [False, True, False])
    np.testing.assert_array_equal(venv.state[[0, 2]], before[[0, 2]])
    assert not np.array_equal(venv.state[1], before[1])


@pytest.mark.parametrize(
    ("name", "text", "match"),
    [
        ("empty.csv", "", "holds no points"),
        ("blank.csv", "\n\n  \n", "holds no points"),
        ("comments.csv", "# x, y\n# nothing else\n", "holds no points"),
        ("header.csv", "x,y\n0,0\n1,1\n2,0\n3,1\n", "malformed waypoint file"),
        ("ragged.csv", "0,0\n1,1,2\n2,0\n3,1\n", "malformed waypoint file"),
        ("words.txt", "zero zero\none one\n", "malformed waypoint file"),
        ("far.csv", "0,0\n1e200,1\n2,0\n3,1\n", r"waypoints must lie in \[-1e6, 1e6\] m"),
    ],
)
def test_a_bad_waypoint_file_is_one_line_and_no_numpy_warning(tmp_path: FsPath, name, text, match):
    (tmp_path / name).write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # loadtxt's "input contained no data" must not leak
        with pytest.raises(EvaluationError, match=match) as caught:
            load_waypoints(tmp_path / name)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("dtype", [bool, complex])
def test_a_waypoint_array_file_of_booleans_or_complex_numbers_is_refused(tmp_path: FsPath, dtype):
    np.save(tmp_path / "points.npy", np.array(POINTS, dtype=dtype))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(EvaluationError, match="non-numeric"):
            load_waypoints(tmp_path / "points.npy")


# ----------------------------------------------------------------------------- the docs
def test_the_docs_ranges_table_is_the_ranges():
    doc = (FsPath(__file__).resolve().parents[1] / "docs" / "environment.md").read_text()
    table = doc.split("<!-- ranges")[1].split("<!-- /ranges -->")[0]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    expected = [f"| `{key}` | {r.interval} | {r.unit or '–'} | {r.why} |" for key, r in RANGES.items()]
    assert rows == expected
