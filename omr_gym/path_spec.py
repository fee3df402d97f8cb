"""The one grammar of path specs: what ``path=`` may be, parsed once into a :class:`PathSpec`.

Every consumer goes through :func:`parse_path_spec`: the env (``gym.make(...,
path=spec)``, :func:`omr_gym.closed_loop.make_env_path` and ``path_choices``), the batched
env, :func:`make_path`, the evaluation CLI (``evaluate.py --path``) and behaviour cloning's
task paths.  The kinds of spec:

=============  ================================================  ===========================
kind           spec                                              path
=============  ================================================  ===========================
``named``      ``"eight"``, ``"circle"``, ``"line"``, ``"random"``   the paper's figure-eight
                                                                 (Eq. 14), a 1 m circle, a
                                                                 10 m line, a random smooth
                                                                 closed curve (from ``rng``)
``sized``      ``"circle:R"``, ``"line:L"``                      a circle of radius R m, a
                                                                 line of length L m
``waypoints``  an N x 2 array or nested list of numbers (m)      a spline through them
``object``     a :class:`omr_gym.paths.Path`                     itself
``choice``     a non-empty list or tuple of closed named or      one drawn per reset
               sized specs (``["eight", "circle:0.7", "random"]``)
``file``       a string naming a file (a path separator or a     none: the CLI reads the
               suffix, ``"points.csv"``)                          file, then parses the points
=============  ================================================  ===========================

Every spec but an object is JSON-serialisable, so ``env.spec.to_json()`` works with it.
Waypoint files are the command line's notion: the env refuses a ``file`` spec with a
message saying so, and ``harness.settings.resolve_path`` reads the file and parses the
points as a ``waypoints`` spec.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

import numpy as np

from omr_gym.choices import Choice
from omr_gym.paths import PATH_NAMES, Circle, FigureEight, Line, Path, WaypointPath, random_closed_curve, waypoint_array
from omr_gym.validation import RANGES, in_range, real_array

__all__ = ["PATH_CHOICES", "PathKind", "PathSpec", "UnknownPathError", "make_path", "parse_path_spec"]

#: The built-in paths by name, but ``"random"`` (a new curve from the generator).
_NAMED: dict[str, type[Path]] = {"eight": FigureEight, "circle": Circle, "line": Line}
#: The paths that take a size in m (``"circle:R"``: the radius, ``"line:L"``: the length).
_SIZED: dict[str, Callable[..., Path]] = {"circle": Circle, "line": Line}
_SIZED_TEXT = "'circle:<radius m>', 'line:<length m>'"

#: What ``path=`` accepts, for messages.
PATH_CHOICES = (
    f"{', '.join(PATH_NAMES)}, {_SIZED_TEXT}, a Path object, an N x 2 waypoint array or a list of closed path names"
)


class UnknownPathError(ValueError):
    """A spec that is no kind of path spec (a command line names its own choices on it)."""


class PathKind(Choice):
    """The kind of a path spec (the module docstring's table)."""

    NAMED = "named"
    SIZED = "sized"
    WAYPOINTS = "waypoints"
    OBJECT = "object"
    CHOICE = "choice"
    FILE = "file"


@dataclass(frozen=True, eq=False)
class PathSpec:
    """A parsed path spec: its kind and its values (build it with :meth:`build`).

    Attributes:
        kind: What the spec is.
        name: The path's name (``named`` and ``sized``).
        size: The circle's radius or the line's length in m (``sized``).
        waypoints: The (N, 2) points in m (``waypoints``).
        path: The object (``object``).
        choices: The entries of a ``choice``, each ``named`` or ``sized`` and closed.
        file: The file name (``file``).
    """

    kind: PathKind
    name: str | None = None
    size: float | None = None
    waypoints: np.ndarray | None = None
    path: Path | None = None
    choices: tuple[PathSpec, ...] = ()
    file: str | None = None

    @property
    def closed(self) -> bool:
        """Whether the path is a loop (a ``choice``: its entries all are; ``waypoints`` are open; a ``file``: False)."""
        if self.kind is PathKind.OBJECT:
            return bool(self.path.closed)  # type: ignore[union-attr]
        if self.kind in (PathKind.NAMED, PathKind.SIZED):
            return self.name == "random" or bool(_NAMED[self.name].closed)  # type: ignore[index]
        return self.kind is PathKind.CHOICE

    @property
    def random(self) -> bool:
        """Whether the spec is ``"random"``: a new curve at every reset."""
        return self.kind is PathKind.NAMED and self.name == "random"

    def build(self, orientation: Any = None, rng: np.random.Generator | int | None = None) -> Path:
        """The path of a one-path spec.

        Args:
            orientation: theta_d for a path the spec builds: None (3 pi / 2), a number in
                rad or an :class:`omr_gym.paths.Orientation`.  A ``Path`` object carries its own.
            rng: The generator (or seed) that ``"random"`` draws its curve from.

        Returns:
            The path.

        Raises:
            ValueError: A ``choice`` or ``file`` spec, an orientation beside a ``Path`` object,
                or waypoints that do not make a path.
        """
        if self.kind is PathKind.OBJECT:
            if orientation is not None:
                raise ValueError("pass the orientation to the Path object itself, not beside it")
            return self.path  # type: ignore[return-value]
        if self.kind is PathKind.NAMED:
            if self.random:
                return random_closed_curve(rng, orientation=orientation)
            return _NAMED[self.name](orientation=orientation)  # type: ignore[index]
        if self.kind is PathKind.SIZED:
            return _SIZED[self.name](self.size, orientation=orientation)  # type: ignore[index]
        if self.kind is PathKind.WAYPOINTS:
            return WaypointPath(self.waypoints, orientation=orientation)
        if self.kind is PathKind.FILE:
            raise ValueError(
                f"path {self.file!r} names a file; the env takes the waypoints themselves (an N x 2 array in m): "
                "load the file first (evaluate.py --path reads CSV, whitespace and .npy files)"
            )
        raise ValueError("a path choice is not one path: the env draws one of its entries at each reset")


def parse_path_spec(spec: Any) -> PathSpec:
    """Parse a path spec (the module docstring's grammar).

    Args:
        spec: A name, ``"circle:R"`` / ``"line:L"``, an N x 2 waypoint array or nested list
            (m), a :class:`omr_gym.paths.Path`, a list or tuple of closed names for a path
            choice, a file name, or a :class:`PathSpec` (returned as it is).

    Returns:
        The parsed spec.

    Raises:
        UnknownPathError: A spec of no kind (an unknown name), naming what is accepted.
        ValueError: One line naming the spec and what is wrong: a size that is not a
            positive number of metres, outside 1e-3 to 1e6 m or given to a path without one,
            an empty choice or an open or non-name entry of one, waypoints that are not real
            numbers (booleans and complex numbers refused) or lie outside +-1e6 m
            (docs/environment.md, "Ranges").
    """
    if isinstance(spec, PathSpec):
        return spec
    if isinstance(spec, Path):
        return PathSpec(PathKind.OBJECT, path=spec)
    if isinstance(spec, str):
        return _parse_text(spec)
    if isinstance(spec, (list, tuple)) and (not spec or any(isinstance(entry, str) for entry in spec)):
        return _parse_choice(spec)
    if isinstance(spec, (np.ndarray, list, tuple)):
        message = (
            "path waypoints must be an N x 2 array of numbers (x, y in m: finite and real, no booleans); "
            f"valid paths: {PATH_CHOICES}"
        )
        points = waypoint_array(real_array("path waypoints", spec, message))  # numbers, then their range
        return PathSpec(PathKind.WAYPOINTS, waypoints=points)
    raise UnknownPathError(f"unknown path {spec!r}; valid names: {PATH_CHOICES}")


def _parse_text(spec: str) -> PathSpec:
    if spec in PATH_NAMES:
        return PathSpec(PathKind.NAMED, name=spec)
    name, colon, size = spec.partition(":")
    if colon and name in PATH_NAMES:
        if name not in _SIZED:
            raise ValueError(f"unknown path {spec!r}: {name} takes no size; sizes are given as {_SIZED_TEXT}")
        label = f"the size in path {spec!r}"
        try:
            value = float(size)
        except ValueError:
            value = math.nan
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{label} must be a positive number of metres, in {RANGES['path size']}")
        return PathSpec(PathKind.SIZED, name=name, size=in_range(label, value, "path size"))
    if os.sep in spec or "/" in spec or PurePath(spec).suffix:
        return PathSpec(PathKind.FILE, file=spec)
    raise UnknownPathError(f"unknown path {spec!r}; valid names: {PATH_CHOICES}")


def _parse_choice(spec: list[Any] | tuple[Any, ...]) -> PathSpec:
    if not spec:
        raise ValueError("path=[] is empty; a path choice lists one or more closed path names")
    entries = []
    for entry in spec:
        if not isinstance(entry, str):
            raise ValueError(f"path choice {spec!r}: every entry must be a path name (a str), got {entry!r}")
        parsed = _parse_text(entry)
        if parsed.kind not in (PathKind.NAMED, PathKind.SIZED):
            raise ValueError(f"path choice {spec!r}: {entry!r} is not a path name; a choice lists closed path names")
        if not parsed.closed:
            raise ValueError(f"path choice {spec!r}: {entry!r} is an open path; a choice lists closed paths only")
        entries.append(parsed)
    return PathSpec(PathKind.CHOICE, choices=tuple(entries))


def make_path(spec: Any = "eight", rng: np.random.Generator | int | None = None, orientation: Any = None) -> Path:
    """The path of a one-path spec: a name, ``"circle:R"``, ``"line:L"``, a Path or waypoints.

    Names: ``"eight"`` (the paper's, Eq. 14), ``"circle"`` (radius 1 m), ``"line"``
    (10 m along x), ``"random"`` (a random smooth closed curve drawn from ``rng``).

    Args:
        spec: Any spec of :func:`parse_path_spec` but a choice or a file.
        rng: The generator (or seed) for ``"random"``.
        orientation: theta_d (:meth:`PathSpec.build`).

    Returns:
        The path.

    Raises:
        ValueError: A spec the grammar refuses, a choice, a file, or waypoints that do not
            make a path.
    """
    return parse_path_spec(spec).build(orientation, rng)
