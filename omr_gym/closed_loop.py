"""What both envs do around the maths: the env's path, and when an episode ends."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from omr_gym.backend import NUMPY, Namespace, Value, new_named
from omr_gym.config import EnvConfig
from omr_gym.dynamics import LawEvaluation
from omr_gym.info import EpisodeEnd
from omr_gym.path_spec import PathKind, parse_path_spec
from omr_gym.paths import Path, TangentOrientation

__all__ = [
    "STANDSTILL_STEPS",
    "draw_path",
    "episode_end",
    "make_env_path",
    "path_choices",
    "standstill_steps",
    "warn_standstill",
]

#: Consecutive steps at a standstill (5 s) after which the env warns, once, that the robot stands still.
STANDSTILL_STEPS = 100
_STANDSTILL_ARRAY, _ONE = np.array(STANDSTILL_STEPS), np.array(1)
#: A u_R of at most this fraction of u_ref counts as a standstill (0.2 mm/s at u_ref = 0.2 m/s).
STANDSTILL_FRACTION = 1e-3
STANDSTILL_MESSAGE = (
    "OMRPathFollow-v0: u_R has been at most a thousandth of u_ref for 100 steps (5 s), so the robot stands still "
    "and its errors never change (a parked policy). A Gaussian policy on the raw Box(0, u_max) starts at "
    "u_R = 0 (its mean is 0): build the env with action_scale='unit' (actions in [-1, 1] map onto [0, u_max], "
    "so a fresh policy drives at u_max / 2); under action_scale='unit' the policy's action sits at -1. "
    "See docs/environment.md, 'Action'."
)


def standstill_steps(count: Any, u_R: Any, config: EnvConfig) -> Any:
    """The count of consecutive standstill steps after a step at u_R (m/s; a float or an (N,) array).

    Warns (:func:`warn_standstill`) when a count reaches :data:`STANDSTILL_STEPS`, under either
    action scale: the check is on u_R, not on the action.
    """
    still = u_R <= STANDSTILL_FRACTION * config.u_ref
    if isinstance(count, np.ndarray):  # (the integers as 0-d arrays: a ufunc converts a Python int at every call)
        count = (count + _ONE) * still  # count + 1 where still, else 0 (one product: cheaper than np.where)
        if np.count_nonzero(count == _STANDSTILL_ARRAY):  # a third of .any()'s instructions (no ufunc reduction)
            warn_standstill()
        return count
    count = count + 1 if still else 0
    if count == STANDSTILL_STEPS:
        warn_standstill()
    return count


def warn_standstill() -> None:
    """Warn (once per call site and message, through Gymnasium's logger) that the robot stands still."""
    gym.logger.warn(STANDSTILL_MESSAGE)


def make_env_path(spec: Any, theta_d: Any, rng: np.random.Generator | int | None) -> Path:
    """The path for the env arguments ``path=spec`` and ``theta_d``.

    Args:
        spec: A one-path spec of :func:`omr_gym.path_spec.parse_path_spec`: ``"eight"``,
            ``"circle"``, ``"line"``, ``"random"``, ``"circle:R"`` (a circle of radius R m),
            ``"line:L"`` (a line of length L m), a ``Path`` or an N x 2 waypoint array or
            nested list.  Every spec but a ``Path`` object is JSON-serialisable, so
            ``env.spec.to_json()`` works with it.
        theta_d: None (the path's default, 3 pi / 2), a number in rad, ``"tangent"`` or an
            ``Orientation``.
        rng: the generator (or seed) that ``"random"`` draws its curve from.

    Returns:
        The path.

    Raises:
        ValueError: A spec the grammar refuses (a file name, a choice), or ``theta_d``
            beside a ``Path`` object.
    """
    parsed = parse_path_spec(spec)
    if parsed.kind is PathKind.OBJECT and theta_d is not None:
        raise ValueError("give theta_d to the Path object itself when passing a Path")
    return parsed.build(_orientation(theta_d), rng)


#: One entry of a path choice: a built named path, or None for a new random curve at each draw.
PathChoice = tuple[Path | None, ...]


def path_choices(spec: Any, theta_d: Any) -> PathChoice | None:
    """The paths of a path choice (``path=["eight", "circle", "random"]``), or None for any other spec.

    A path choice is a non-empty list or tuple of names of closed paths (``"eight"``,
    ``"circle"``, ``"circle:R"``, ``"random"``); every reset draws one of them uniformly
    from the reset's generator (:func:`draw_path`).  The named paths are built here once.

    Args:
        spec: The env's ``path`` argument.
        theta_d: As :func:`make_env_path`.

    Returns:
        One entry per name (None for ``"random"``), or None if ``spec`` is not a list or tuple
        of names (waypoint arrays, given as nested lists of numbers, are not a choice).

    Raises:
        ValueError: A spec the grammar refuses: an empty choice, an entry that is not a
            name, or an open path (a line).
    """
    parsed = parse_path_spec(spec)
    if parsed.kind is not PathKind.CHOICE:
        return None
    orientation = _orientation(theta_d)
    return tuple(None if entry.random else entry.build(orientation) for entry in parsed.choices)


def draw_path(choices: PathChoice, theta_d: Any, rng: np.random.Generator) -> Path:
    """One path of a path choice, drawn uniformly from ``rng`` (then a curve from it for ``"random"``).

    Args:
        choices: From :func:`path_choices`.
        theta_d: As :func:`make_env_path`.
        rng: The episode's generator (the single env's ``np_random``, the batched env's sub-env's).

    Returns:
        The episode's path.
    """
    chosen = choices[int(rng.integers(len(choices)))]
    return make_env_path("random", theta_d, rng) if chosen is None else chosen


def _orientation(theta_d: Any) -> Any:
    """The orientation a spec's path is built with: ``"tangent"`` is the path's tangent."""
    return TangentOrientation() if isinstance(theta_d, str) and theta_d == "tangent" else theta_d


def episode_end(config: EnvConfig, path: Path, ev: LawEvaluation, s: Value, xp: Namespace = NUMPY) -> EpisodeEnd:
    """Whether the episode ends after a step, and why.

    ``off_path``: the robot is farther than ``max_distance`` from its virtual vehicle (or
    its state is NaN); ``path_end``: s reached the end of an open path.
    """
    near = xp.sqrt(ev.x_e * ev.x_e + ev.y_e * ev.y_e) <= config.max_distance
    off_path = xp.logical_not(near)
    if not path.closed:
        at_end = s >= path.length
    elif xp.name == "math":
        at_end = False
    else:  # a loop has no end: False of s's shape (what (s >= L) & False gives, without its two array operations)
        at_end = np.zeros(np.shape(s), dtype=bool)
    return new_named(EpisodeEnd, (off_path, at_end))
