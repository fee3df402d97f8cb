"""An evaluation run's settings, validated before any work: :func:`build_config`.

Starts: on the figure-eight without seeds, the paper's start (``scenario="paper"``, see
:mod:`omr_gym.scenarios`).  On any other path without seeds, the same initial error in the
path frame at s = 0 (x_e, y_e, theta_e of the paper's start), so runs on different paths
begin equally far from their path.  With ``seeds = N``, N random starts drawn by
``env.reset(seed=i)``, i = 0..N-1 (the env's random initial condition).

A run may perturb the robot (``perturbation``, ``perturbation_scale``: the env options of
docs/robustness.md, the same for every agent) and run its rollouts on a Ray cluster
(``ray_address``, :mod:`harness.ray_backend`) instead of the local process pool.
"""

from __future__ import annotations

import math
import os
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from harness.catalogue import (
    AGENT_CHOICES,
    DEFAULT_AGENTS,
    POLICY_MODELS,
    AgentKind,
    AgentSpec,
    UnknownAgentError,
    agent_spec,
    module_available,
    parse_saturation,
)
from omr_gym.config import EPISODE_SECONDS, PAPER
from omr_gym.path_spec import PathKind, UnknownPathError, make_path, parse_path_spec
from omr_gym.paths import PATH_NAMES
from omr_gym.perturbation import PerturbationPreset, make_perturbation
from omr_gym.validation import non_negative_float, non_negative_int, positive_float, positive_int

__all__ = [
    "CLI_PATH_CHOICES",
    "CLUSTER_EXTRA",
    "EvalConfig",
    "EvaluationError",
    "build_config",
    "check_perturbation",
    "check_ray_address",
    "load_waypoints",
    "resolve_path",
]

_PERTURBATION_CHOICES = ", ".join(p.value for p in PerturbationPreset)
#: How to install Ray, for the messages that need it.
CLUSTER_EXTRA = "pip install 'omr-gym[cluster]'"

#: What ``--path`` accepts, for messages.
CLI_PATH_CHOICES = (
    f"{', '.join(PATH_NAMES)}, circle:<radius m>, line:<length m> or a waypoint file (CSV/whitespace N x 2, or .npy)"
)


class EvaluationError(ValueError):
    """Bad evaluation settings; the message is one line naming the valid choices."""


@dataclass(frozen=True)
class EvalConfig:
    """A validated evaluation run (build it with :func:`build_config`).

    Attributes:
        agents: what to evaluate, in column order.
        path: the env's ``path`` argument (a name, ``circle:R``, ``line:L`` or an N x 2
            waypoint array, m).
        path_label: the ``--path`` value: the path spec or the waypoint file.
        episode_seconds: episode length in s (the paper: 60 s).
        seeds: 0 for the fixed start, N for N random starts.
        workers: processes for the rollouts (1 = in this process).
        notes: what was skipped or overridden, for the report.
        dt: the sampling period in s.
        perturbation: the env's ``perturbation`` preset (docs/robustness.md), every agent's.
        perturbation_scale: the env's ``perturbation_scale``.
        ray_address: run the rollouts on this Ray cluster (``"auto"``, ``"local"``, an
            address), or None for the local process pool.
    """

    agents: tuple[AgentSpec, ...]
    path: Any = "eight"
    path_label: str = "eight"
    episode_seconds: float = EPISODE_SECONDS
    seeds: int = 0
    workers: int = 1
    notes: tuple[str, ...] = ()
    dt: float = PAPER.dt
    perturbation: str = "nominal"
    perturbation_scale: float = 1.0
    ray_address: str | None = None

    @property
    def env_options(self) -> dict[str, Any]:
        """The env options of the run's perturbation (the same for every agent)."""
        return {"perturbation": self.perturbation, "perturbation_scale": self.perturbation_scale}

    @property
    def perturbed(self) -> bool:
        """Whether the plant differs from the law's model (a preset at scale 0 does not)."""
        return not make_perturbation(self.perturbation).scaled(self.perturbation_scale).nominal

    @property
    def steps(self) -> int:
        """Number of control steps K (the initial sample makes K + 1 samples)."""
        return max(1, round(self.episode_seconds / self.dt))

    @property
    def start(self) -> str:
        """``"paper"``, ``"paper-errors"`` (the paper's initial error on another path) or ``"random"``."""
        if self.seeds > 0:
            return "random"
        return "paper" if self.path_label == "eight" else "paper-errors"

    @property
    def is_paper_setup(self) -> bool:
        """Whether Table 1's numbers are comparable: the nominal robot on the figure-eight for 60 s."""
        return self.path_label == "eight" and math.isclose(self.episode_seconds, EPISODE_SECONDS) and not self.perturbed

    def spec(self, name: str) -> AgentSpec:
        """The agent called ``name``."""
        return next(s for s in self.agents if s.name == name)


def _read_points(fname: FsPath) -> Any:
    try:
        if fname.suffix.lower() == ".npy":
            return np.load(fname, allow_pickle=False)
        text = fname.read_text()
        with warnings.catch_warnings():
            # an empty file: NumPy warns and returns an empty array, which load_waypoints names in one line
            warnings.filterwarnings("ignore", message="loadtxt: input contained no data", category=UserWarning)
            return np.loadtxt(fname, delimiter="," if "," in text else None, ndmin=2, comments="#")
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise EvaluationError(
            f"malformed waypoint file {str(fname)!r} ({first}); expected N x 2 numbers "
            "(x, y in m), comma- or whitespace-separated, or a .npy array"
        ) from None


def load_waypoints(filename: str | os.PathLike[str]) -> np.ndarray:
    """An N x 2 waypoint array in m from a ``.npy`` file or a CSV / whitespace text file.

    Raises:
        EvaluationError: the file is missing, malformed, not N x 2, not finite, or does
            not make a usable path (fewer than 4 distinct points, a cusp).
    """
    fname = FsPath(filename)
    if not fname.is_file():
        what = "is not a file" if fname.exists() else "does not exist"
        raise EvaluationError(f"waypoint file {str(fname)!r} {what}; valid paths: {CLI_PATH_CHOICES}")
    raw = np.asarray(_read_points(fname))
    if raw.size == 0:
        raise EvaluationError(
            f"malformed waypoint file {str(fname)!r}: it holds no points; expected N x 2 numbers (x, y in m)"
        )
    pts = raw.astype(float) if raw.dtype.kind in "iuf" else None  # booleans and complex numbers are no coordinates
    if pts is None or pts.ndim != 2 or pts.shape[1] != 2:
        shape = f"non-numeric ({raw.dtype})" if pts is None else f"shape {pts.shape}"
        raise EvaluationError(
            f"malformed waypoint file {str(fname)!r}: got {shape}; expected N x 2 numbers (x, y in m)"
        )
    try:
        make_path(pts)  # the file's points through the env's path grammar
    except ValueError as exc:
        raise EvaluationError(f"unusable waypoint file {str(fname)!r}: {exc}") from None
    return pts


def resolve_path(path: str) -> tuple[Any, str]:
    """(the env's ``path`` argument, the label) for a ``--path`` value.

    The value is parsed by the env's grammar (:func:`omr_gym.path_spec.parse_path_spec`):
    a name or ``circle:R`` / ``line:L`` is passed to the env as it is; a file name
    (with a path separator or a suffix) is read by :func:`load_waypoints`.

    Raises:
        EvaluationError: an unknown path, a bad size, or a missing or unusable waypoint file.
    """
    try:
        spec = parse_path_spec(path) if isinstance(path, str) else None
    except UnknownPathError:
        spec = None
    except ValueError as exc:
        raise EvaluationError(str(exc)) from None
    if spec is None:
        raise EvaluationError(f"unknown path {path!r}; valid choices: {CLI_PATH_CHOICES}")
    if spec.kind is PathKind.FILE:
        return load_waypoints(path), path
    return path, path


def _check(validator: Any, value: Any, message: str) -> Any:
    """``validator(name, value)``, its ValueError turned into ``EvaluationError(message)``."""
    try:
        return validator("value", value)
    except ValueError:
        raise EvaluationError(f"{message}, got {value!r}") from None


def _requested_names(agents: Sequence[str] | None, horizons: Sequence[int]) -> list[str]:
    if isinstance(agents, str):
        agents = agents.split(",")
    requested = [a.strip().upper() for a in agents if a.strip()] if agents is not None else []
    if agents is not None and not requested:
        raise EvaluationError(f"no agents given; valid choices: {AGENT_CHOICES}")
    return requested + [f"MPC{h}" for h in horizons]


def _unavailable(spec: AgentSpec, has_mpc: bool, has_policy: bool) -> str | None:
    """Why ``spec`` cannot run here, or None."""
    if spec.kind == AgentKind.MPC and not has_mpc:
        return f"{spec.name} skipped: agents.mpc (the MPC expert) is not installed"
    if spec.kind == AgentKind.POLICY and not has_policy:
        return f"{spec.name} skipped: agents.policy (the trained-policy loader) is not installed"
    if spec.kind == AgentKind.POLICY and not FsPath(str(spec.model)).is_file():
        return f"{spec.name} skipped: model file {spec.model} does not exist"
    return None


def _available_specs(specs: list[AgentSpec], requested: list[str], notes: list[str]) -> list[AgentSpec]:
    """The specs that can run; a skipped default is noted, a skipped request refused."""
    has_mpc, has_policy = module_available("agents.mpc"), module_available("agents.policy")
    available = []
    for spec in specs:
        problem = _unavailable(spec, has_mpc, has_policy)
        if problem is None:
            available.append(spec)
        elif spec.name in requested:
            raise EvaluationError(problem.replace(" skipped:", " unavailable:"))
        else:
            notes.append(problem)
    if not available:
        raise EvaluationError(f"no agent is available to evaluate; valid choices: {AGENT_CHOICES}")
    return available


def _agent_specs(
    agents: Sequence[str] | None, horizons: Sequence[int], saturation: str | None, models_dir: FsPath, notes: list[str]
) -> list[AgentSpec]:
    requested = _requested_names(agents, horizons)
    defaults = (
        []
        if agents is not None
        else [*DEFAULT_AGENTS, *(n for n, f in POLICY_MODELS.items() if (models_dir / f).is_file())]
    )
    try:
        override = parse_saturation(saturation) if saturation is not None else None
        specs = [agent_spec(n, override, models_dir) for n in dict.fromkeys([*defaults, *requested])]
    except UnknownAgentError as exc:
        raise EvaluationError(str(exc)) from None
    available = _available_specs(specs, requested, notes)
    if override is not None:
        users = [s.name for s in available if s.kind != AgentKind.CONSTANT]
        notes.append(
            f"saturation {saturation} applied to {', '.join(users) or 'no agent'}; "
            "NC/VC/VS/TP keep the strategy that defines them"
        )
    return available


def check_perturbation(preset: Any, scale: Any) -> tuple[str, float]:
    """(preset name, scale) checked as the env checks them.

    Raises:
        EvaluationError: an unknown preset (the message names the valid ones), a scale
            that is not a non-negative number, or one that takes a range out of its bounds.
    """
    try:
        name = PerturbationPreset.parse(preset).value if isinstance(preset, str) else None
    except ValueError:
        name = None
    if name is None:
        raise EvaluationError(f"unknown perturbation {preset!r}; valid choices: {_PERTURBATION_CHOICES}")
    k = _check(non_negative_float, scale, "the perturbation scale must be a non-negative number")
    try:
        make_perturbation(name).scaled(k)
    except ValueError as exc:
        raise EvaluationError(f"bad perturbation scale for {name!r}: {exc}") from None
    return name, k


def check_ray_address(address: Any) -> str | None:
    """The Ray address (None: the process pool); Ray must be installed to use one.

    Raises:
        EvaluationError: an empty address, or Ray missing (the message names the extra).
    """
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise EvaluationError(
            f"the Ray address must be 'auto', 'local' or a cluster address (host:port), got {address!r}"
        )
    if not module_available("ray"):
        raise EvaluationError(f"--ray-address needs Ray, which is not installed; install it with {CLUSTER_EXTRA}")
    return address.strip()


def build_config(
    agents: Sequence[str] | None = None,
    path: str = "eight",
    saturation: str | None = None,
    horizons: Sequence[int] = (),
    seeds: int = 0,
    episode_seconds: float = EPISODE_SECONDS,
    workers: int = 1,
    models_dir: str | os.PathLike[str] = "models",
    perturbation: str = "nominal",
    perturbation_scale: float = 1.0,
    ray_address: str | None = None,
) -> EvalConfig:
    """Validate every setting and return the run's :class:`EvalConfig`.

    Args:
        agents: catalogue names (case-insensitive), or None for the default set: the
            paper's columns, FS, and PPO / BC when their model files exist in
            ``models_dir``; in the default set MPC columns are skipped (with a note) while
            ``agents.mpc`` is not installed, PPO / BC while ``agents.policy`` is not.
            Agents named explicitly must be available.
        path: a path spec (a name, ``circle:R``, ``line:L``) or a waypoint file.
        saturation: the strategy for MPC / FS / PPO / BC (:func:`parse_saturation`).
        horizons: extra MPC horizons in steps (adds MPC<h> columns).
        seeds: 0 for the paper's start, N for N random starts.
        episode_seconds: the episode's length in s.
        workers: processes for the rollouts.
        models_dir: the folder of ``ppo_omr.zip`` and ``bc_omr.zip``.
        perturbation: the env's perturbation preset for every agent (docs/robustness.md).
        perturbation_scale: the factor on the preset's ranges (>= 0).
        ray_address: a Ray cluster for the rollouts (:func:`check_ray_address`).

    Raises:
        EvaluationError: a bad setting, in one line naming the valid choices.
    """
    seconds = _check(positive_float, episode_seconds, "episode seconds must be a positive number of seconds")
    n_seeds = _check(non_negative_int, seeds, "seeds must be a non-negative integer (0 = the paper's start)")
    n_workers = _check(positive_int, workers, "workers must be a positive integer")
    steps = [_check(positive_int, h, "MPC horizons must be positive integers (steps)") for h in horizons]
    preset, scale = check_perturbation(perturbation, perturbation_scale)
    address = check_ray_address(ray_address)
    notes: list[str] = []
    # Ray's workers do not run in this folder: they get the model files by absolute name.
    models = FsPath(models_dir).resolve() if address is not None else FsPath(models_dir)
    specs = _agent_specs(agents, steps, saturation, models, notes)
    env_path, label = resolve_path(path)
    return EvalConfig(
        tuple(specs), env_path, label, seconds, n_seeds, n_workers, tuple(notes), PAPER.dt, preset, scale, address
    )
