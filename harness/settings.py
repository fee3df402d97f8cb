"""An evaluation run's settings, validated before any work: :func:`build_config`.

Starts: on the figure-eight without seeds, the paper's start (``scenario="paper"``, see
:mod:`omr_gym.scenarios`).  On any other path without seeds, the same initial error in the
path frame at s = 0 (x_e, y_e, theta_e of the paper's start), so runs on different paths
begin equally far from their path.  With seeds, random starts drawn by ``env.reset(seed=i)``
for each reset seed i (the env's random initial condition): ``seeds=N`` is i = 0..N-1, and
:func:`harness.suites.parse_seeds` also takes ranges and lists (``"7000-7019"``, ``"3,5,9"``).

Besides the catalogue's agents (:mod:`harness.catalogue`), a run evaluates any
Stable-Baselines3 zip (``policies``, ``[NAME=]PATH``) and any Python controller
(``controllers``, ``[NAME=]module:callable``, :mod:`harness.controllers`); each becomes an
:class:`~harness.catalogue.AgentSpec` that worker processes rebuild from strings.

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
    DEFAULT_POLICIES,
    HISTORY,
    POLICY_MODELS,
    AgentKind,
    AgentSpec,
    UnknownAgentError,
    agent_spec,
    module_available,
    parse_saturation,
)
from harness.controllers import parse_entry_point, split_name
from harness.suites import parse_seeds
from harness.zoo import feasible_speed_reading
from omr_gym.config import EPISODE_SECONDS, PAPER, Observation
from omr_gym.path_spec import PathKind, UnknownPathError, make_path, parse_path_spec
from omr_gym.paths import PATH_NAMES
from omr_gym.perturbation import PerturbationPreset, make_perturbation
from omr_gym.validation import non_negative_float, positive_float, positive_int

__all__ = [
    "CLI_PATH_CHOICES",
    "CLUSTER_EXTRA",
    "EvalConfig",
    "EvaluationError",
    "build_config",
    "check_observation",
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
        seeds: the reset seeds of the random starts; empty for the fixed start.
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
    seeds: tuple[int, ...] = ()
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
        if self.seeds:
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


def _saturation(saturation: str | None) -> tuple[str, float] | None:
    """The saturation override (:func:`parse_saturation`), None when not given."""
    try:
        return parse_saturation(saturation) if saturation is not None else None
    except UnknownAgentError as exc:
        raise EvaluationError(str(exc)) from None


def _agent_specs(
    agents: Sequence[str] | None,
    horizons: Sequence[int],
    saturation: str | None,
    models_dir: FsPath,
    notes: list[str],
    own: int = 0,
) -> list[AgentSpec]:
    """The catalogue's specs; beside ``own`` user agents, none of the defaults unless named."""
    if isinstance(agents, str):
        agents = agents.split(",")
    if own and not any(a.strip() for a in agents or ()):
        requested, defaults = [f"MPC{h}" for h in horizons], []
    else:
        requested = _requested_names(agents, horizons)
        defaults = (
            []
            if agents is not None
            else [*DEFAULT_AGENTS, *(n for n in DEFAULT_POLICIES if (models_dir / POLICY_MODELS[n]).is_file())]
        )
    override = _saturation(saturation)
    try:
        specs = [agent_spec(n, override, models_dir) for n in dict.fromkeys([*defaults, *requested])]
    except UnknownAgentError as exc:
        raise EvaluationError(str(exc)) from None
    available = _available_specs(specs, requested, notes) if specs or not own else []
    if override is not None:
        users = [s.name for s in available if s.kind != AgentKind.CONSTANT] + (["the user's agents"] if own else [])
        notes.append(
            f"saturation {saturation} applied to {', '.join(users) or 'no agent'}; "
            "NC/VC/VS/TP keep the strategy that defines them"
        )
    return available


_OBSERVATION_CHOICES = ", ".join(o.value for o in Observation)


def check_observation(observation: Any) -> str | None:
    """The ``--observation`` variant (None: not given).

    Raises:
        EvaluationError: an unknown variant, naming the valid ones.
    """
    if observation is None:
        return None
    try:
        return Observation.parse(observation).value
    except ValueError:
        raise EvaluationError(f"unknown observation {observation!r}; valid choices: {_OBSERVATION_CHOICES}") from None


def _zip_observation(path: FsPath, observation: str | None, option: str) -> str | None:
    """The variant a zip without the project's metadata is read with (None: the metadata's).

    Its observation space says it (:func:`agents.loading.inspect_zip`); ``--observation`` must
    agree, and decides only where the size fits two readings (``"extended+history"`` with or
    without the design constants: with it, the commands only).

    Raises:
        EvaluationError: a zip that is not an SB3 save of a supported algorithm, spaces that do
            not fit the env, or an ``--observation`` that does not fit (one line).
    """
    from agents.loading import UnrecordedDesignError, inspect_zip  # SB3: only reading a zip's spaces
    from agents.model_files import read_zip

    try:
        if read_zip(path)[1] is not None:
            inspect_zip(path)  # the metadata decides; the checks still run here
            return None
        try:
            checked = inspect_zip(path)
        except UnrecordedDesignError as exc:
            if observation != HISTORY:
                raise EvaluationError(
                    f"{option}: {path} has no project metadata and its {exc.size} observation values fit two "
                    f"readings ('{HISTORY}' with or without the design constants): pass --observation {HISTORY} for "
                    f"the extended observation and the last {exc.size - 10} commands sent"
                ) from None
            checked = inspect_zip(path, HISTORY, design_context=False)
    except (OSError, ValueError) as exc:
        if isinstance(exc, EvaluationError):
            raise
        raise EvaluationError(f"{option}: {' '.join(str(exc).split())}") from None
    if observation is not None and observation != checked.observation:
        raise EvaluationError(
            f"{option}: --observation {observation} does not fit: the zip's policy observes {checked.size} values, "
            f"the {checked.observation!r} observation (drop --observation)"
        )
    return checked.observation


def _policy_specs(
    texts: Sequence[str], override: tuple[str, float] | None, observation: str | None, absolute: bool
) -> list[AgentSpec]:
    """An AgentSpec per ``[NAME=]PATH`` (the name defaults to the file's stem)."""
    sat, share = override or ("clip", 0.5)
    specs = []
    for text in texts:
        name, where = split_name(text)
        option = f"--policy {text}"
        if not where:
            raise EvaluationError(f"--policy takes [NAME=]PATH to a Stable-Baselines3 zip, got {text!r}")
        path = FsPath(where)
        if not path.is_file():
            what = "is not a file" if path.exists() else "does not exist"
            raise EvaluationError(f"{option}: {where!r} {what}; --policy takes a Stable-Baselines3 zip")
        variant = _zip_observation(path, observation, option)
        model = str(path.resolve() if absolute else path)
        reading = feasible_speed_reading(path)  # a zip of an rl-zoo3 run: its saved env_wrapper
        feasible = None if reading is None else (reading["centre"], reading["u_ref"])
        kind = AgentKind.POLICY.value
        specs.append(
            AgentSpec(name or path.stem, kind, sat, share, model=model, observation=variant, feasible=feasible)
        )
    return specs


def _live_spec(agent: Any, observation: str, sat: str, share: float) -> AgentSpec:
    """A controller object or factory passed from Python (run in this process only)."""
    if callable(getattr(agent, "act", None)) and callable(getattr(agent, "reset", None)):
        name, factory = type(agent).__name__, (lambda: agent)
    elif callable(agent):
        name, factory = getattr(agent, "__name__", type(agent).__name__), agent
    else:
        raise EvaluationError(
            f"a controller must be 'module:callable', a controller object (reset() and act(obs, info)) or a "
            f"factory returning one, got a {type(agent).__name__}"
        )
    return AgentSpec(name, AgentKind.CONTROLLER.value, sat, share, observation=observation, factory=factory)


def _controller_specs(
    items: Sequence[Any], override: tuple[str, float] | None, observation: str | None
) -> list[AgentSpec]:
    """An AgentSpec per ``[NAME=]module:callable`` (the name defaults to the callable's) or live object."""
    sat, share = override or ("clip", 0.5)
    variant = observation or Observation.ERRORS.value
    specs = []
    for item in items:
        if not isinstance(item, str):
            specs.append(_live_spec(item, variant, sat, share))
            continue
        name, entry = split_name(item)
        try:
            _, attr = parse_entry_point(entry)
        except ValueError as exc:
            raise EvaluationError(f"--agent: {exc}") from None
        parts = attr.split(".")
        default = parts[-2] if len(parts) > 1 and parts[-1] == "from_env" else parts[-1]
        specs.append(
            AgentSpec(name or default, AgentKind.CONTROLLER.value, sat, share, observation=variant, entry_point=entry)
        )
    return specs


def _unique_names(specs: Sequence[AgentSpec]) -> None:
    """Refuse two agents of one name (case-insensitive): their results would share a column."""
    seen: dict[str, str] = {}
    for spec in specs:
        key = spec.name.upper()
        if key in seen:
            raise EvaluationError(
                f"two agents are named {spec.name!r}; name them: --policy NAME=PATH, --agent NAME=module:callable"
            )
        seen[key] = spec.name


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
    seeds: Any = 0,
    episode_seconds: float = EPISODE_SECONDS,
    workers: int = 1,
    models_dir: str | os.PathLike[str] = "models",
    perturbation: str = "nominal",
    perturbation_scale: float = 1.0,
    ray_address: str | None = None,
    policies: Sequence[str] = (),
    controllers: Sequence[Any] = (),
    observation: str | None = None,
) -> EvalConfig:
    """Validate every setting and return the run's :class:`EvalConfig`.

    Args:
        agents: catalogue names (case-insensitive), or None for the default set: the
            paper's columns, FS, and PPO / BC when their model files exist in
            ``models_dir``; in the default set MPC columns are skipped (with a note) while
            ``agents.mpc`` is not installed, PPO / BC while ``agents.policy`` is not.
            Agents named explicitly must be available.  With ``policies`` or ``controllers``
            and no ``agents``, no catalogue agent but the ``horizons``' MPCs.
        path: a path spec (a name, ``circle:R``, ``line:L``) or a waypoint file.
        saturation: the strategy for MPC / FS / PPO / BC and the user's agents
            (:func:`parse_saturation`).
        horizons: extra MPC horizons in steps (adds MPC<h> columns).
        seeds: the random starts' reset seeds (:func:`harness.suites.parse_seeds`: N for
            0..N-1, ``"A-B"``, ``"a,b,c"`` or a sequence); 0 for the paper's start.
        episode_seconds: the episode's length in s.
        workers: processes for the rollouts.
        models_dir: the folder of ``ppo_omr.zip`` and ``bc_omr.zip``.
        perturbation: the env's perturbation preset for every agent (docs/robustness.md).
        perturbation_scale: the factor on the preset's ranges (>= 0).
        ray_address: a Ray cluster for the rollouts (:func:`check_ray_address`).
        policies: Stable-Baselines3 zips, ``[NAME=]PATH`` (the column is NAME, default the
            file's stem); a zip without the project's metadata is read off its spaces.
        controllers: Python controllers, ``[NAME=]module:callable``
            (:mod:`harness.controllers`; the column defaults to the callable's name); from
            Python also a controller object or a factory, run in this process only
            (``workers=1``, no Ray).
        observation: the variant of the zips without metadata whose spaces do not say it,
            and of the controllers' env (default ``"errors"``).

    Raises:
        EvaluationError: a bad setting, in one line naming the valid choices (a zip is read
            here; :func:`harness.grid.check_agents` then tries every user agent on the env).
    """
    seconds = _check(positive_float, episode_seconds, "episode seconds must be a positive number of seconds")
    try:
        reset_seeds = parse_seeds(seeds)
    except ValueError as exc:
        raise EvaluationError(str(exc)) from None
    n_workers = _check(positive_int, workers, "workers must be a positive integer")
    steps = [_check(positive_int, h, "MPC horizons must be positive integers (steps)") for h in horizons]
    preset, scale = check_perturbation(perturbation, perturbation_scale)
    address = check_ray_address(ray_address)
    notes: list[str] = []
    # Ray's workers do not run in this folder: they get the model files by absolute name.
    models = FsPath(models_dir).resolve() if address is not None else FsPath(models_dir)
    variant = check_observation(observation)
    own = len(policies) + len(controllers)
    specs = _agent_specs(agents, steps, saturation, models, notes, own)
    override = _saturation(saturation)
    specs += _policy_specs(policies, override, variant, address is not None)
    specs += _controller_specs(controllers, override, variant)
    _unique_names(specs)
    if any(s.factory is not None for s in specs) and (n_workers != 1 or address is not None):
        raise EvaluationError("controller objects run in this process: pass workers=1 and no ray_address")
    env_path, label = resolve_path(path)
    return EvalConfig(
        tuple(specs), env_path, label, seconds, reset_seeds, n_workers, tuple(notes), PAPER.dt, preset, scale, address
    )
