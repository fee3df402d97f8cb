"""The options of ``train.py``: one :class:`TrainOptions` field per command-line option.

Each field carries its default, its ``--help`` text and its check (``field(metadata=...)``),
so the command line (:mod:`harness.training`) is generated from the fields and every
default has one source.  An instance validates itself on construction: a value out of
range raises :class:`OptionsError` naming the field, before any work is done.

Enumerated options are :class:`~omr_gym.choices.Choice` enums: :class:`Paths` (the path
distributions of :data:`PATH_DISTRIBUTIONS`), :class:`Activation`,
:class:`agents.bc.Expert`, :class:`omr_gym.config.Observation` and
:class:`omr_gym.perturbation.PerturbationPreset`.

Domain randomisation (``perturbation`` and ``perturbation_scales``): the training env's
sub-envs and the demonstration episodes are spread round-robin over the scales of the
preset; :meth:`TrainOptions.history_length` is the number of commands sent that an
``"extended+history"`` policy observes, the largest delay over the scales (at least 1).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.bc import Expert
from omr_gym.choices import Choice
from omr_gym.config import Observation
from omr_gym.history import check_error_history
from omr_gym.perturbation import PRESETS, PerturbationPreset
from omr_gym.validation import (
    boolean,
    finite_float,
    non_negative_float,
    non_negative_int,
    positive_float,
    positive_int,
)

__all__ = [
    "PATH_DISTRIBUTIONS",
    "Activation",
    "OptionsError",
    "Paths",
    "TrainOptions",
    "path_counts",
]


class Paths(Choice):
    """The path distribution of the demonstrations, the DAgger rounds and PPO's sub-envs."""

    EIGHT = "eight"
    CIRCLE = "circle"
    CIRCLES = "circles"  # circles of radii 0.7, 1.0, 1.3 and 1.6 m
    RANDOM = "random"
    MIX = "mix"  # eight, circles and random curves


class Activation(Choice):
    """The activation of the hidden layers of the policy and of the value network."""

    RELU = "relu"
    TANH = "tanh"


#: Path distributions: task path spec (:func:`agents.bc.make_path_spec`) -> share.
PATH_DISTRIBUTIONS: dict[Paths, dict[str, float]] = {
    Paths.EIGHT: {"eight": 1.0},
    Paths.CIRCLE: {"circle": 1.0},
    Paths.CIRCLES: {"circle:0.7": 0.25, "circle": 0.25, "circle:1.3": 0.25, "circle:1.6": 0.25},
    Paths.RANDOM: {"random": 1.0},
    Paths.MIX: {
        "eight": 0.4,
        "circle:0.7": 0.05,
        "circle": 0.05,
        "circle:1.3": 0.05,
        "circle:1.6": 0.05,
        "random": 0.4,
    },
}


def path_counts(paths: Paths | str, total: int) -> list[str]:
    """``total`` task path specs with the shares of the distribution ``paths`` (largest remainders)."""
    distribution = PATH_DISTRIBUTIONS[Paths.parse(paths)]
    specs, shares = list(distribution), np.array(list(distribution.values()), dtype=float)
    exact = shares / shares.sum() * total
    counts = np.floor(exact).astype(int)
    for i in np.argsort(exact - counts)[::-1][: total - counts.sum()]:
        counts[i] += 1
    return [s for s, c in zip(specs, counts, strict=True) for _ in range(c)]


class OptionsError(ValueError):
    """A bad option value; ``field`` is the option's field name, the message starts with it."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(message)
        self.field = field_name


Check = Callable[[str, Any], Any]


def _choice(cls: type[Choice], allowed: tuple[Choice, ...] | None = None) -> Check:
    members = tuple(cls) if allowed is None else allowed

    def check(name: str, value: Any) -> Choice:
        try:
            parsed = cls.parse(value)
        except (ValueError, TypeError):
            parsed = None
        if parsed not in members:
            valid = ", ".join(c.value for c in members)
            raise ValueError(f"{name} must be one of {valid}; got {value!r}")
        return parsed

    return check


def _seed(name: str, value: Any) -> int:
    v = non_negative_int(name, value)
    if v >= 2**32:  # NumPy's legacy global seed, which SB3 sets, takes 32 bits
        raise ValueError(f"{name} must be below 2**32, got {value!r}")
    return v


def _discount(name: str, value: Any) -> float:
    v = finite_float(name, value)
    if not 0.0 < v <= 1.0:
        raise ValueError(f"{name} must lie in (0, 1], got {value!r}")
    return v


def _margin(name: str, value: Any) -> float:
    v = finite_float(name, value)
    if not 0.0 <= v < 1.0:
        raise ValueError(f"{name} must lie in [0, 1), got {value!r}")
    return v


def _batch(name: str, value: Any) -> int:
    v = positive_int(name, value)
    if v < 2:  # PPO normalises the advantages over a minibatch
        raise ValueError(f"{name} must be at least 2, got {value!r}")
    return v


def _layers(name: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, (str, bytes)) or not hasattr(value, "__iter__"):
        raise ValueError(f"{name} must be a list of layer sizes, got {value!r}")
    sizes = tuple(value)
    if not sizes:
        raise ValueError(f"{name} must name at least one hidden layer")
    try:
        return tuple(positive_int(name, s) for s in sizes)
    except ValueError:
        raise ValueError(f"{name} must be positive layer sizes, got {list(sizes)!r}") from None


def _folder(name: str, value: Any) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name} must be a folder name, got {value!r}")
    existing = Path(value)
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise ValueError(f"{name} {value!r}: {existing} is not a folder")
    if existing.exists() and not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"{name} {value!r}: {existing} is not writable")
    return value


def _optional_file(name: str, value: Any) -> str | None:
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name} must be a file name, got {value!r}")
    return value


def _scales(name: str, value: Any) -> tuple[float, ...]:
    """One or more scales >= 0; strings may hold several, comma-separated (``"0,0.5,1"``)."""
    items = (
        [value]
        if isinstance(value, (str, bytes, int, float))
        else list(value)
        if hasattr(value, "__iter__")
        else [value]
    )
    parts: list[Any] = []
    for item in items:
        parts.extend(p for p in item.split(",") if p.strip()) if isinstance(item, str) else parts.append(item)
    if not parts:
        raise ValueError(f"{name} must name at least one scale")
    try:
        scales = tuple(non_negative_float(name, float(p) if isinstance(p, str) else p) for p in parts)
    except (ValueError, TypeError):
        raise ValueError(f"{name} must be scales >= 0, got {value!r}") from None
    return scales


def _mapping(name: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ValueError(f"{name} must be a dict, got {value!r}")
    return value


def _doc(help: str, check: Check, cli: bool = True) -> dict[str, Any]:
    """A field's metadata: its ``--help`` text, its check, whether it is a command-line option."""
    return {"help": help, "check": check, "cli": cli}


@dataclass(frozen=True)
class TrainOptions:
    """Options of ``train.py`` (the defaults are the shipped model's run).

    Every field is described by its ``metadata["help"]`` (``python train.py --help``); an
    instance holds the parsed values (enums for the enumerated options, a tuple for
    ``net_arch``) and raises :class:`OptionsError` on construction for a bad value.
    """

    total_timesteps: int = field(
        default=50_000,
        metadata=_doc(
            "PPO environment steps in all (0: behaviour cloning only); with --resume, the new total "
            "(default there: the run's own)",
            non_negative_int,
        ),
    )
    num_envs: int = field(default=16, metadata=_doc("sub-envs of the batched training env", positive_int))
    seed: int = field(
        default=0,
        metadata=_doc("seed of torch, the demonstrations' and the training env's starts (all >= 100000)", _seed),
    )
    observation: Observation = field(
        default=Observation.EXTENDED,
        metadata=_doc(
            "observation variant: errors, extended or extended+history (the extended values and the last D "
            "commands sent, D the largest delay over --perturbation-scales, at least 1)",
            _choice(Observation),
        ),
    )
    perturbation: PerturbationPreset = field(
        default=PerturbationPreset.NOMINAL,
        metadata=_doc(
            "perturbation preset of the training env and the demonstrations: nominal, mild, realistic or harsh "
            "(docs/robustness.md)",
            _choice(PerturbationPreset),
        ),
    )
    perturbation_scales: tuple[float, ...] = field(
        default=(1.0,),
        metadata=_doc(
            "domain randomisation: perturbation_scale of the sub-envs and demonstration episodes, spread "
            "round-robin over them (e.g. 0 0.5 1 1.5 or 0,0.5,1,1.5; repeat a scale to weight it)",
            _scales,
        ),
    )
    paths: Paths = field(
        default=Paths.MIX,
        metadata=_doc(
            "path distribution: eight, circle, circles, random or mix (eight, circles and random curves)",
            _choice(Paths),
        ),
    )
    expert: Expert = field(
        default=Expert.MPC15,
        metadata=_doc(
            "expert for BC and DAgger: mpc15, mpc3, oracle (MPC15 handed each episode's true plant: a teacher "
            "on a perturbed robot, training-time only) or feasible (closed-form baseline, for tests)",
            _choice(Expert),
        ),
    )
    expert_lookahead: bool = field(
        default=False,
        metadata=_doc(
            "the expert labels each state with its u_R at the TRUE state the command will act from, after the "
            "commands in flight (simulated on a copy of the env; training-time only, agents.oracle)",
            boolean,
        ),
    )
    design_context: bool = field(
        default=False,
        metadata=_doc(
            "with extended+history: the policy also observes the plant's design constants (delay, motor time "
            "constant, battery sag range: omr_gym.history.design_values), what the robust MPC plans with, so one "
            "policy can tell the nominal robot from a perturbed one",
            boolean,
        ),
    )
    error_history: int = field(
        default=0,
        metadata=_doc(
            "with extended+history: the policy also observes the measured errors (x_e, y_e, theta_e) of the last K "
            "sampling instants (omr_gym.history.CommandHistory's error_history), the memory that shows how the robot "
            "answered its commands (0: none; at most 20)",
            lambda name, value: check_error_history(value, name),
        ),
    )
    demo_noise: float = field(
        default=0.0,
        metadata=_doc(
            "standard deviation in m/s of Gaussian noise on the expert's u_R when it drives the demonstrations "
            "(DART: the labels stay the expert's), so that the commands sent are not the labels themselves",
            non_negative_float,
        ),
    )
    bc_episodes: int = field(
        default=120, metadata=_doc("expert demonstration episodes (0: PPO from scratch)", non_negative_int)
    )
    bc_steps: int = field(default=400, metadata=_doc("steps per demonstration episode", positive_int))
    bc_epochs: int = field(default=80, metadata=_doc("epochs of the supervised fit (each round)", positive_int))
    bc_batch_size: int = field(default=256, metadata=_doc("samples per Adam step of the supervised fit", positive_int))
    bc_learning_rate: float = field(
        default=2e-3,
        metadata=_doc("initial Adam learning rate of the supervised fit (cosine decay to 0)", positive_float),
    )
    label_margin: float = field(
        default=0.005,
        metadata=_doc(
            "BC/DAgger labels min(expert u_R, (1 - label_margin) * largest feasible u_R): the fit's error "
            "then lands inside the wheel limit where the expert rides it (0: the expert's own u_R)",
            _margin,
        ),
    )
    limit_weight: float = field(
        default=300.0,
        metadata=_doc(
            "weight of a one-sided BC penalty max(0, u_R - largest feasible u_R)^2 on the network's output",
            non_negative_float,
        ),
    )
    dagger_rounds: int = field(
        default=2,
        metadata=_doc("DAgger rounds after the first fit (the expert labels the learner's states)", non_negative_int),
    )
    dagger_episodes: int = field(default=60, metadata=_doc("learner episodes per DAgger round", positive_int))
    workers: int = field(default=2, metadata=_doc("processes for demonstrations and DAgger", positive_int))
    guard: bool = field(
        default=True,
        metadata=_doc(
            "the shipped policy clamps u_R to the closed-form largest feasible speed (as the MPC's last guard "
            "does); DAgger's learner drives through it",
            boolean,
        ),
    )
    ppo_guard: bool = field(
        default=False,
        metadata=_doc(
            "apply the guard inside PPO's training env too (off: PPO feels its own over-limit actions "
            "through the env's clip saturation and wheel_penalty)",
            boolean,
        ),
    )
    learning_rate: float = field(
        default=5e-6,
        metadata=_doc(
            "PPO learning rate (low, so that PPO refines the cloned policy instead of replacing it)", positive_float
        ),
    )
    n_steps: int = field(default=256, metadata=_doc("PPO rollout length per sub-env", positive_int))
    batch_size: int = field(default=1024, metadata=_doc("PPO minibatch size (2 .. n_steps * num_envs)", _batch))
    n_epochs: int = field(default=5, metadata=_doc("PPO epochs per rollout", positive_int))
    clip_range: float = field(
        default=0.01,
        metadata=_doc(
            "PPO clip range (small, so that each update moves the cloned policy only a little; at 0.1 PPO made "
            "the clone worse on the paper scenario, docs/training.md)",
            positive_float,
        ),
    )
    gamma: float = field(default=0.99, metadata=_doc("discount, in (0, 1]", _discount))
    gae_lambda: float = field(default=0.95, metadata=_doc("PPO's GAE lambda, in (0, 1]", _discount))
    log_std_init: float = field(
        default=-5.0,
        metadata=_doc("initial log standard deviation of the Gaussian policy (-5: std 0.0067 m/s)", finite_float),
    )
    net_arch: tuple[int, ...] = field(
        default=(64, 64), metadata=_doc("hidden layers of the policy and of the value network", _layers)
    )
    activation: Activation = field(
        default=Activation.RELU,
        metadata=_doc(
            "activation of the hidden layers: relu (fits the kink of min(u_R, limit) closely) or tanh",
            _choice(Activation),
        ),
    )
    wheel_penalty: float = field(
        default=100.0,
        metadata=_doc(
            "training-only wheel_penalty of the env, felt by PPO (the evaluation uses the default env, w = 0)",
            non_negative_float,
        ),
    )
    validation_episodes: int = field(
        default=32,
        metadata=_doc(
            "PPO's validation starts (seeds 400000 up, never an evaluation start): the run keeps the policy "
            "weights, among the starting policy's and those every --eval-freq steps and at the end, with the "
            "lowest mean episode cost on them (raw network, clip saturation, wheel_penalty 0; harness.validation_set); "
            "0: no selection, the last weights; nominal runs only (ignored under --perturbation or extended+history)",
            non_negative_int,
        ),
    )
    validation_far_share: float = field(
        default=0.25,
        metadata=_doc(
            "share of the validation starts moved a further 0.5-1.0 m from the path (a long transient at the "
            "wheel limit, as from the paper's start), in [0, 1)",
            _margin,
        ),
    )
    eval_freq: int = field(
        default=25_000, metadata=_doc("PPO steps between evaluations against MPC15 on the paper scenario", positive_int)
    )
    checkpoint_freq: int = field(default=25_000, metadata=_doc("PPO steps between checkpoints", positive_int))
    output_dir: str = field(default="runs", metadata=_doc("parent directory of the run directory", _folder))
    resume: str | None = field(
        default=None,
        metadata=_doc(
            "checkpoint zip to continue from: its run directory and options are reused, up to the run's "
            "total (or --total-timesteps); only --total-timesteps and --progress may be given with it",
            _optional_file,
        ),
    )
    progress: bool = field(default=True, metadata=_doc("show progress bars", boolean))
    extra: dict[str, Any] = field(
        default_factory=dict, metadata=_doc("internal: anything else recorded with the run", _mapping, cli=False)
    )

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            try:
                value = f.metadata["check"](f.name, getattr(self, f.name))
            except ValueError as exc:
                raise OptionsError(f.name, str(exc)) from None
            object.__setattr__(self, f.name, value)  # frozen: the parsed value replaces the given one
        for scale in self.perturbation_scales:
            try:
                PRESETS[self.perturbation].scaled(scale)
            except ValueError as exc:
                raise OptionsError("perturbation_scales", f"perturbation_scales: {exc}") from None
        if self.ppo_guard and self.observation is Observation.EXTENDED_HISTORY:
            raise OptionsError(
                "ppo_guard", "ppo_guard: the guard inside PPO's env would change the commands the history records"
            )
        if self.expert is Expert.ORACLE and self.expert_lookahead:
            raise OptionsError(
                "expert_lookahead",
                "expert_lookahead: the oracle MPC predicts through the delay itself; drop --expert-lookahead",
            )
        if self.design_context and self.observation is not Observation.EXTENDED_HISTORY:
            raise OptionsError(
                "design_context",
                f"design_context: the design constants follow the command history; pass --observation "
                f"extended+history (got {self.observation.value})",
            )
        if self.error_history and self.observation is not Observation.EXTENDED_HISTORY:
            raise OptionsError(
                "error_history",
                f"error_history: the past errors follow the command history; pass --observation extended+history "
                f"(got {self.observation.value})",
            )
        if self.design_context and self.perturbation is PerturbationPreset.NOMINAL:
            raise OptionsError(
                "design_context",
                "design_context: on the nominal robot the design constants are 0 at every scale, so they tell the "
                "policy nothing; pass --perturbation (e.g. realistic) with --perturbation-scales",
            )
        rollout = self.n_steps * self.num_envs
        if self.batch_size > rollout:
            raise OptionsError(
                "batch_size",
                f"batch_size {self.batch_size} exceeds a PPO rollout, n_steps * "
                f"num_envs = {self.n_steps} * {self.num_envs} = {rollout}",
            )

    @property
    def randomised(self) -> bool:
        """Whether the training env differs from the nominal one (a preset, or scales other than 1)."""
        return self.perturbation is not PerturbationPreset.NOMINAL or self.perturbation_scales != (1.0,)

    def delays(self) -> tuple[int, ...]:
        """The plant's delay in steps at each of ``perturbation_scales``."""
        return tuple(PRESETS[self.perturbation].scaled(k).delay_steps for k in self.perturbation_scales)

    def history_length(self) -> int:
        """D, the commands sent an ``"extended+history"`` policy observes: the largest delay, at least 1."""
        return max(1, *self.delays())

    def scale_of(self, k: int) -> float:
        """The perturbation scale of episode or sub-env ``k``: round-robin over ``perturbation_scales``."""
        return self.perturbation_scales[k % len(self.perturbation_scales)]

    def scale_groups(self, n: int) -> dict[float, list[int]]:
        """Episodes or sub-envs ``0..n-1`` grouped by :meth:`scale_of`, the scales in their first order."""
        groups: dict[float, list[int]] = {}
        for k in range(n):
            groups.setdefault(self.scale_of(k), []).append(k)
        return groups

    def observed_history(self) -> int:
        """D, the commands sent every env appends to its observation (0: the env's own observation)."""
        return self.history_length() if self.observation is Observation.EXTENDED_HISTORY else 0

    def env_kwargs(self, scale: float) -> dict[str, Any]:
        """The perturbation keyword arguments of an env at ``scale`` (none in the nominal setting)."""
        if not self.randomised:
            return {}
        return {"perturbation": self.perturbation.value, "perturbation_scale": scale}

    def validate(self) -> TrainOptions:
        """The options checked again (an instance is checked on construction); returns ``self``."""
        dataclasses.replace(self)
        return self

    def to_json(self) -> dict[str, Any]:
        """The options as JSON values (enum values, ``net_arch`` as a list): ``args.json``."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = (
                value.value if isinstance(value, Choice) else list(value) if isinstance(value, tuple) else value
            )
        return out

    @classmethod
    def from_json(cls, saved: dict[str, Any]) -> TrainOptions:
        """The options of an ``args.json``; runs saved before an option existed ran as its legacy value.

        Raises:
            OptionsError: an unknown or a bad value (the message names it).
        """
        if not isinstance(saved, dict):
            raise OptionsError("args", f"the saved options must be a JSON object, got {saved!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(saved) - names)
        if unknown:
            raise OptionsError(unknown[0], f"unknown options {unknown}")
        legacy = {"ppo_guard": saved.get("guard", True), "activation": "tanh", "label_margin": 0.0, "limit_weight": 0.0}
        legacy |= {"bc_batch_size": 256, "bc_learning_rate": 1e-3, "clip_range": 0.1, "validation_episodes": 0}
        return cls(**{**legacy, **saved})

    @staticmethod
    def help_of(name: str) -> str:
        """The ``--help`` text of the field ``name``."""
        return str(_FIELDS[name].metadata["help"])


_FIELDS = {f.name: f for f in dataclasses.fields(TrainOptions)}
