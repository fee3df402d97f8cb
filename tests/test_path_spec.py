"""omr_gym/path_spec.py: one grammar of path specs for the env, the batched env, the CLI and BC."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from conftest import WAYPOINTS

from agents.bc import make_path_spec
from harness.settings import EvaluationError, build_config, resolve_path
from omr_gym import ENV_ID
from omr_gym.path_spec import PathKind, UnknownPathError, make_path, parse_path_spec
from omr_gym.paths import PATH_NAMES, Circle, FigureEight, Line, WaypointPath
from omr_gym.vector_env import OMRPathFollowVectorEnv


@pytest.mark.parametrize(
    ("spec", "kind", "values"),
    [
        ("eight", PathKind.NAMED, {"name": "eight"}),
        ("random", PathKind.NAMED, {"name": "random"}),
        ("circle:0.8", PathKind.SIZED, {"name": "circle", "size": 0.8}),
        ("line:4", PathKind.SIZED, {"name": "line", "size": 4.0}),
        ("points.csv", PathKind.FILE, {"file": "points.csv"}),
        ("data/points", PathKind.FILE, {"file": "data/points"}),
    ],
)
def test_a_string_spec_parses_into_its_kind_and_values(spec, kind, values):
    parsed = parse_path_spec(spec)
    assert parsed.kind is kind
    assert {key: getattr(parsed, key) for key in values} == values


def test_arrays_objects_and_choices_parse_into_their_kinds():
    waypoints = parse_path_spec(WAYPOINTS.tolist())
    assert waypoints.kind is PathKind.WAYPOINTS and waypoints.waypoints.shape == (6, 2)
    circle = Circle(0.5)
    assert parse_path_spec(circle).path is circle
    choice = parse_path_spec(("eight", "circle:0.7", "random"))
    assert choice.kind is PathKind.CHOICE
    assert [(c.kind, c.name, c.size) for c in choice.choices] == [
        (PathKind.NAMED, "eight", None),
        (PathKind.SIZED, "circle", 0.7),
        (PathKind.NAMED, "random", None),
    ]
    assert parse_path_spec(choice) is choice


@pytest.mark.parametrize(
    ("spec", "error", "match"),
    [
        ("spiral", UnknownPathError, r"unknown path 'spiral'; valid names: eight, circle, line, random"),
        ("circle:", ValueError, r"the size in path 'circle:' must be a positive number of metres"),
        ("circle:-1", ValueError, r"must be a positive number of metres"),
        ("circle:nan", ValueError, r"must be a positive number of metres"),
        ("line:inf", ValueError, r"must be a positive number of metres"),
        ("eight:2", ValueError, r"eight takes no size; sizes are given as 'circle:<radius m>'"),
        ("random:3", ValueError, r"random takes no size"),
        ([], ValueError, r"path=\[\] is empty"),
        (["eight", "line:3"], ValueError, r"'line:3' is an open path"),
        (["eight", "points.csv"], ValueError, r"'points.csv' is not a path name"),
        (["eight", 3], ValueError, r"every entry must be a path name"),
        ([[0.0, 0.0], [1.0]], ValueError, r"waypoints must be an N x 2 array of numbers"),
        (3.5, UnknownPathError, r"unknown path 3.5"),
    ],
)
def test_bad_specs_raise_one_line_naming_them(spec, error, match):
    with pytest.raises(error, match=match) as caught:
        parse_path_spec(spec)
    assert "\n" not in str(caught.value)


def test_make_path_builds_every_one_path_kind_and_refuses_the_others():
    assert [type(make_path(name, rng=0)).__name__ for name in PATH_NAMES] == [
        "FigureEight",
        "Circle",
        "Line",
        "StarCurve",
    ]
    assert make_path("circle:0.8").radius == 0.8 and make_path("line:3").length == 3.0
    assert isinstance(make_path(WAYPOINTS), WaypointPath)
    eight = FigureEight()
    assert make_path(eight) is eight
    with pytest.raises(ValueError, match="not beside it"):
        make_path(eight, orientation=0.0)
    with pytest.raises(ValueError, match="a path choice is not one path"):
        make_path(["eight", "circle"])
    with pytest.raises(ValueError, match="names a file; the env takes the waypoints themselves"):
        make_path("points.csv")


def test_the_env_refuses_a_file_name_saying_the_cli_reads_files():
    with pytest.raises(ValueError, match=r"path 'points.csv' names a file"):
        gym.make(ENV_ID, path="points.csv")
    with pytest.raises(ValueError, match=r"names a file"):
        OMRPathFollowVectorEnv(num_envs=2, path="points.csv")


@pytest.mark.parametrize("spec", ["eight", "circle", "line", "random", "circle:0.8", "line:3"])
def test_every_string_spec_the_env_takes_the_cli_and_bc_take_as_it_is(spec):
    env = gym.make(ENV_ID, path=spec)
    assert json.loads(env.spec.to_json())["kwargs"]["path"] == spec
    assert resolve_path(spec) == (spec, spec)
    assert make_path_spec(spec) == spec
    config = build_config(agents=["VC"], path=spec)
    assert config.path == spec and config.path_label == spec


def test_the_sized_spec_builds_the_same_path_in_the_env_the_cli_and_bc():
    radius = gym.make(ENV_ID, path=resolve_path("circle:0.8")[0]).unwrapped.path.radius
    assert radius == gym.make(ENV_ID, path=make_path_spec("circle:0.8")).unwrapped.path.radius == 0.8
    assert gym.make(ENV_ID, path="line:3").unwrapped.path.length == Line(3.0).length


def test_the_cli_reads_a_waypoint_file_then_parses_its_points(tmp_path):
    t = np.linspace(0.0, 2.0 * np.pi, 30, endpoint=False)
    points = np.column_stack([np.cos(t), np.sin(t)])
    np.save(tmp_path / "loop.npy", points)
    env_path, label = resolve_path(str(tmp_path / "loop.npy"))
    np.testing.assert_array_equal(env_path, points)
    assert label == str(tmp_path / "loop.npy")
    assert parse_path_spec(env_path).kind is PathKind.WAYPOINTS


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ("eigth", r"unknown path 'eigth'; valid choices: eight, circle, line, random, circle:<radius m>"),
        ("circle:x", r"the size in path 'circle:x' must be a positive number of metres"),
        ("eight:2", r"eight takes no size"),
    ],
)
def test_the_cli_says_what_is_wrong_in_one_line(spec, match):
    with pytest.raises(EvaluationError, match=match) as caught:
        resolve_path(spec)
    assert "\n" not in str(caught.value)


def test_bc_refuses_a_task_path_that_is_not_a_name_or_a_sized_spec():
    for spec in ("points.csv", ["eight"], "square"):
        with pytest.raises(ValueError):
            make_path_spec(spec)
