"""What a policy zip must hold, checked before a model is built, and the loaders of its algorithms.

:func:`inspect_zip` reads a zip's SB3 ``data`` member and its ``omr_gym.json``
(:mod:`agents.model_files`) and refuses, with one ``ValueError`` naming the mismatch, an
algorithm that :data:`ALGORITHMS` does not hold, an observation space that is not a 1-D Box
of 3 (``"errors"``), 10 (``"extended"``) or 10 + D (``"extended+history"``, 1 <= D <= 20;
13 + D with ``design_context``) values, and an action space that is not
``Box(0, u_max, (1,))`` or ``Box(-1, 1, (1,))``.  The observation variant, the history
length D and the design flag are inferred here (from the metadata, else the space's
size); :func:`check_model_spaces` and :func:`model_stamp` apply the same rules to a live
model, for :func:`agents.policy.save_policy`.
"""

from __future__ import annotations

import importlib.util
import json
import math
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from gymnasium import spaces

from agents.mlp import Layer, ppo_layers, ppo_reference, sac_layers, squashed_reference, td3_layers
from agents.model_files import METADATA_NAME, read_zip
from omr_gym import ENV_ID
from omr_gym.config import PAPER, Observation, make_config
from omr_gym.history import DESIGN_SIZE, ERROR_SIZE, check_error_history
from omr_gym.observation import observation_space
from omr_gym.perturbation import MAX_DELAY_STEPS
from omr_gym.validation import boolean, is_number, positive_float

__all__ = [
    "ALGORITHMS",
    "CONTRIB_EXTRA",
    "DEFAULT_U_MAX",
    "HISTORY",
    "OBSERVATION_SIZES",
    "Algorithm",
    "UnrecordedDesignError",
    "ZipCheck",
    "action_scale_of",
    "algorithm_of_model",
    "check_model_spaces",
    "design_flag",
    "error_history_of",
    "history_length",
    "history_spec",
    "inspect_zip",
    "model_stamp",
    "observation_size",
    "observation_variant",
    "spaces_of_data",
    "variant_of_size",
]

#: The variant that appends the last D commands sent to the extended observation (10 + D values).
HISTORY = Observation.EXTENDED_HISTORY.value

#: The fixed-size observation variants of ``OMRPathFollow-v0`` and their sizes (the env's own spaces).
OBSERVATION_SIZES: dict[str, int] = {
    o.value: int(observation_space(make_config(observation=o)).shape[0])
    for o in (Observation.ERRORS, Observation.EXTENDED)
}
_EXTENDED_SIZE = OBSERVATION_SIZES[Observation.EXTENDED.value]

#: The env's default u_max in m/s, assumed when the metadata does not record one.
DEFAULT_U_MAX = PAPER.u_max


# --------------------------------------------------------------------------- algorithms

#: What an off-policy zip is loaded with: its schedules are not needed to act (and may be
#: closures of the library that trained it, as rl-zoo3's are).
_INFERENCE_ONLY = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0}
#: How to install sb3-contrib, for the messages that need it.
CONTRIB_EXTRA = "pip install 'omr-gym[contrib]'"


def _loader(package: str, name: str, inference_only: bool) -> Callable[[Path], Any]:
    """Zip path -> ``package.name.load(zip, device="cpu")`` (the package imported then)."""

    def load(zip_path: Path) -> Any:
        import importlib  # torch/SB3: only loading a model needs them

        cls = getattr(importlib.import_module(package), name)
        return cls.load(str(zip_path), device="cpu", **({"custom_objects": _INFERENCE_ONLY} if inference_only else {}))

    return load


@dataclass(frozen=True)
class Algorithm:
    """How :class:`agents.policy.PolicyAgent` runs one SB3 algorithm's policy.

    Attributes:
        load: Zip path -> the model on the CPU.
        layers: Model -> NumPy layers of the deterministic action (before the clip to the
            action space), for :func:`agents.mlp.forward`; None: the library's own
            ``model.predict(obs, deterministic=True)`` acts (a network the NumPy copy does
            not hold: batch renormalisation, an LSTM).
        reference: (model, observations (B, n)) -> the library's own deterministic actions
            (B, 1), which the NumPy layers must reproduce (unused without ``layers``).
        squashed: The layers end in tanh and their output a in [-1, 1] maps affinely onto the
            action space, low + (a + 1) (high - low) / 2, as SB3 does for SAC and TD3; else
            the output is the action itself, clipped to the space (PPO).
        recurrent: The policy keeps a state across an episode's steps (``RecurrentPPO``'s
            LSTM): ``predict`` is given the state and the episode start.
        package: The package that holds the algorithm (``stable_baselines3`` or ``sb3_contrib``).
    """

    load: Callable[[Path], Any]
    layers: Callable[[Any], list[Layer]] | None
    reference: Callable[[Any, Any], Any] | None = None
    squashed: bool = False
    recurrent: bool = False
    package: str = "stable_baselines3"


def _on_policy(package: str, name: str) -> Algorithm:
    """An ``ActorCriticPolicy`` algorithm (PPO, A2C, TRPO): the mean action is the MLP's output."""
    return Algorithm(_loader(package, name, False), ppo_layers, ppo_reference, package=package)


def _off_policy(package: str, name: str, layers: Callable[[Any], list[Layer]]) -> Algorithm:
    """A tanh-squashed actor (SAC, TQC, TD3, DDPG)."""
    return Algorithm(_loader(package, name, True), layers, squashed_reference, squashed=True, package=package)


def _library(package: str, name: str, recurrent: bool = False) -> Algorithm:
    """An algorithm whose policy acts through the library's ``predict``."""
    return Algorithm(_loader(package, name, True), None, recurrent=recurrent, package=package)


#: The algorithms :class:`agents.policy.PolicyAgent` runs, by SB3 class name: Stable-Baselines3's
#: continuous-action ones and sb3-contrib's (when that package is installed).
ALGORITHMS: dict[str, Algorithm] = {
    "PPO": _on_policy("stable_baselines3", "PPO"),
    "A2C": _on_policy("stable_baselines3", "A2C"),
    "SAC": _off_policy("stable_baselines3", "SAC", sac_layers),
    "TD3": _off_policy("stable_baselines3", "TD3", td3_layers),
    "DDPG": _off_policy("stable_baselines3", "DDPG", td3_layers),
    "TRPO": _on_policy("sb3_contrib", "TRPO"),
    "TQC": _off_policy("sb3_contrib", "TQC", sac_layers),
    "CrossQ": _library("sb3_contrib", "CrossQ"),  # batch renormalisation in the actor
    "ARS": _library("sb3_contrib", "ARS"),
    "RecurrentPPO": _library("sb3_contrib", "RecurrentPPO", recurrent=True),
}

#: Algorithms told apart by their policy's module (``stable_baselines3.sac.policies``, ...).
_POLICY_PACKAGES = {"recurrent": "RecurrentPPO", "maskable": "MaskablePPO", "crossq": "CrossQ", "qrdqn": "QRDQN"}


def _algorithm_of_data(raw: Mapping[str, Any]) -> str:
    """The SB3 algorithm that wrote a zip's ``data``, from its policy class and its fields."""
    policy = raw.get("policy_class")
    parts = str(policy.get("__module__", "")).split(".") if isinstance(policy, dict) else []
    if parts[0] in ("stable_baselines3", "sb3_contrib") and parts[-1] == "policies" and parts[-2] != "common":
        name = _POLICY_PACKAGES.get(parts[-2], parts[-2].upper())
        return "DDPG" if name == "TD3" and raw.get("policy_delay") == 1 else name
    if "clip_range" in raw and "n_epochs" in raw:  # the on-policy ActorCriticPolicy family
        return "PPO"
    if "cg_max_steps" in raw:
        return "TRPO"
    if "gae_lambda" in raw:
        return "A2C"
    return "an unrecognised algorithm"


def algorithm_of_model(model: Any) -> Algorithm:
    """The :data:`ALGORITHMS` entry ``model`` is an instance of (by class name, subclasses too).

    Raises:
        ValueError: An algorithm that :data:`ALGORITHMS` does not hold.
    """
    names = [cls.__name__ for cls in type(model).__mro__]
    return _check_algorithm(next((name for name in names if name in ALGORITHMS), names[0]))


def _check_algorithm(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        supported = ", ".join(sorted(ALGORITHMS, key=str.upper))
        raise ValueError(f"unsupported algorithm {name}: PolicyAgent supports {supported}")
    algorithm = ALGORITHMS[name]
    if algorithm.package != "stable_baselines3" and importlib.util.find_spec(algorithm.package) is None:
        raise ValueError(
            f"{name} is an algorithm of sb3-contrib, which is not installed; install it with {CONTRIB_EXTRA}"
        )
    return algorithm


# --------------------------------------------------------------------------- spaces


def spaces_of_data(raw: Mapping[str, Any]) -> tuple[Any, Any]:
    """The observation and action spaces stored in a zip's ``data`` (unpickled, as SB3 does).

    Raises:
        ValueError: A space that cannot be read (e.g. of a package that is not installed) or is missing.
    """
    from stable_baselines3.common.save_util import json_to_data  # torch/SB3: only reading a zip's spaces

    keys = ("observation_space", "action_space")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            stored = json_to_data(json.dumps({key: raw[key] for key in keys if key in raw}))
    except Exception as e:  # e.g. a space class from a package that is not installed
        raise ValueError(f"cannot read the spaces stored in the zip: {e}") from e
    missing = [key for key in keys if key not in stored]
    if missing:
        raise ValueError(f"cannot read the {' and '.join(missing)} stored in the zip")
    return stored["observation_space"], stored["action_space"]


#: The largest ``"extended+history"`` observation: D = MAX_DELAY_STEPS commands and the design constants.
_HISTORY_MAX = _EXTENDED_SIZE + MAX_DELAY_STEPS + DESIGN_SIZE
_SIZES_TEXT = f"3 ('errors'), 10 ('extended') or 11 to {_HISTORY_MAX} ('extended+history')"


def observation_size(space: Any) -> int:
    """The size of a 1-D Box observation space of 3, 10 or 10 + D values.

    Raises:
        ValueError: Another space, naming it.
    """
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"the policy's observation space is {space}, not a 1-D Box of {_SIZES_TEXT} values")
    size = int(space.shape[0])
    if size not in OBSERVATION_SIZES.values() and not _EXTENDED_SIZE < size <= _HISTORY_MAX:
        raise ValueError(
            f"the policy's observation space has {size} values, not {_SIZES_TEXT}: it was not trained on {ENV_ID}"
        )
    return size


def _fits(variant: str, size: int) -> bool:
    """Whether a policy observing ``size`` values takes the observation ``variant``."""
    if variant == HISTORY:
        return _EXTENDED_SIZE < size <= _HISTORY_MAX
    return OBSERVATION_SIZES[variant] == size


def _size_text(variant: str) -> str:
    if variant == HISTORY:
        return f"10 + D (1 <= D <= {MAX_DELAY_STEPS}), plus {DESIGN_SIZE} with the design constants"
    return str(OBSERVATION_SIZES[variant])


def variant_of_size(size: int) -> str:
    """The observation variant a policy observing ``size`` values takes (``"extended+history"`` above 10)."""
    return next((name for name, n in OBSERVATION_SIZES.items() if n == size), HISTORY)


def observation_variant(value: Any) -> str:
    """``value`` as an observation variant, ``"errors"``, ``"extended"`` or ``"extended+history"``.

    Raises:
        ValueError: Another value, naming the valid choices.
    """
    return Observation.parse(value).value


def _commands_in(size: int, design: bool, error_history: int) -> int:
    """The commands of ``size`` observation values besides the extended ones, the K past errors and the constants."""
    return size - _EXTENDED_SIZE - ERROR_SIZE * error_history - (DESIGN_SIZE if design else 0)


def history_length(size: int, design: bool, error_history: int = 0) -> int:
    """D of an ``"extended+history"`` policy observing ``size`` values (design constants, K past errors).

    Raises:
        ValueError: D outside 1 to ``MAX_DELAY_STEPS``.
    """
    length = _commands_in(size, design, error_history)
    if not 1 <= length <= MAX_DELAY_STEPS:
        extra = f", the errors of {error_history} past instants" if error_history else ""
        extra += f" and the {DESIGN_SIZE} design constants" if design else ""
        raise ValueError(
            f"an 'extended+history' policy observes the 10 extended values, 1 to {MAX_DELAY_STEPS} commands{extra}; "
            f"its observation space has {size} values"
        )
    return length


def error_history_of(metadata: Mapping[str, Any] | None, variant: str) -> int:
    """The metadata's ``error_history`` K, the past instants whose errors the policy observes (0 if absent).

    Raises:
        ValueError: Not a whole number in 0 to 20, or recorded for a variant without the history.
    """
    k = check_error_history((metadata or {}).get("error_history", 0), "the metadata's error_history")
    if k and variant != HISTORY:
        raise ValueError(f"the metadata records error_history for an observation={variant!r} policy")
    return k


def design_flag(metadata: Mapping[str, Any] | None, variant: str) -> bool:
    """The metadata's ``design_context`` (False if absent).

    Raises:
        ValueError: It is not a boolean, or is recorded for a variant without the history.
    """
    flag = boolean("the metadata's design_context", (metadata or {}).get("design_context", False))
    if flag and variant != HISTORY:
        raise ValueError(f"the metadata records design_context for an observation={variant!r} policy")
    return flag


_U_MAX_HINT = f"(u_max from the metadata, {DEFAULT_U_MAX} if it has none; pass u_max= for another env)"


def action_scale_of(space: Any, u_max: float, source: str = "the policy's", hint: str = _U_MAX_HINT) -> str:
    """The action scale of ``Box(0, u_max, (1,))`` (``"physical"``) or ``Box(-1, 1, (1,))`` (``"unit"``).

    Float32 round-off is allowed.

    Args:
        space: The action space.
        u_max: The env's u_max in m/s.
        source: Whose space it is, for the message.
        hint: How to fix a wrong bound, for the message.

    Returns:
        ``"physical"`` or ``"unit"``.

    Raises:
        ValueError: Any other space.
    """
    if not isinstance(space, spaces.Box) or space.shape != (1,):
        raise ValueError(f"{source} action space is {space}, not a Box of shape (1,): u_R in [0, u_max] m/s")
    low, high = float(space.low[0]), float(space.high[0])
    if low == -1.0 and high == 1.0:
        return "unit"
    if low != 0.0 or not math.isclose(high, u_max, rel_tol=1e-6):
        raise ValueError(
            f"{source} action space is [{low:g}, {high:g}], not u_R in [0, {u_max:g}] m/s {hint} "
            "(or [-1, 1], action_scale='unit')"
        )
    return "physical"


def check_model_spaces(model: Any, observation: str) -> None:
    """Refuse a model that does not observe ``observation`` or act on u_R in [0, u_max].

    Raises:
        ValueError: Naming the mismatch (and the variant that fits the model's observation space).
    """
    size = observation_size(model.observation_space)
    if not _fits(observation, size):
        raise ValueError(
            f"observation={observation!r} takes {_size_text(observation)} values but the policy's "
            f"observation space has {size}: pass observation={variant_of_size(size)!r}"
        )
    space = model.action_space
    u_max = float(space.high.reshape(-1)[0]) if hasattr(space, "high") else DEFAULT_U_MAX
    action_scale_of(space, u_max, hint="(u_R in m/s, from 0)")


def model_stamp(model: Any, metadata: Mapping[str, Any], observation: str) -> dict[str, Any]:
    """The metadata entries :func:`agents.policy.save_policy` records from the model itself.

    ``env_id``, ``algorithm``, ``u_max``, ``action_scale`` (off the physical scale only) and,
    for ``"extended+history"``, ``history_length``.

    Raises:
        ValueError: An entry of ``metadata`` contradicts one of them.
    """
    unit = float(model.action_space.low.reshape(-1)[0]) == -1.0
    u_max = metadata.get("u_max", DEFAULT_U_MAX) if unit else float(model.action_space.high.reshape(-1)[0])
    stamp: dict[str, Any] = {
        "env_id": ENV_ID,
        "algorithm": type(model).__name__,
        "u_max": u_max,
    }
    if unit:  # recorded only off the default (physical) scale
        stamp["action_scale"] = "unit"
    if observation == HISTORY:
        design = design_flag(metadata, observation)
        errors = error_history_of(metadata, observation)
        stamp["history_length"] = history_length(observation_size(model.observation_space), design, errors)
    for key, value in stamp.items():
        if key in metadata and metadata[key] != value:
            raise ValueError(f"save_policy records {key}={value!r} from the model; got {key}={metadata[key]!r}")
    return stamp


# --------------------------------------------------------------------------- a zip, before its model is built


def _resolve_observation(explicit: Any, metadata: Mapping[str, Any] | None, size: int) -> str:
    """The observation variant: passed, else the metadata's, else the size's; checked against the size.

    A zip without metadata (a plain ``model.save()``) says its variant only through its
    observation space: 3 values are ``"errors"``, 10 ``"extended"``, more ``"extended+history"``.
    """
    if explicit is not None:
        variant, source = observation_variant(explicit), "observation="
    elif metadata is not None and metadata.get("observation") is not None:
        try:
            variant, source = observation_variant(metadata["observation"]), "the metadata"
        except ValueError as e:
            raise ValueError(f"bad observation in {METADATA_NAME}: {e}") from None
    else:
        return variant_of_size(size)
    if not _fits(variant, size):
        raise ValueError(
            f"{source} says observation={variant!r} ({_size_text(variant)} values) but the policy's "
            f"observation space has {size}: pass observation={variant_of_size(size)!r}"
        )
    return variant


class UnrecordedDesignError(ValueError):
    """A history policy's zip whose size fits two readings and records neither (pass ``design_context``).

    Attributes:
        size: The number of values the policy observes.
    """

    def __init__(self, message: str, size: int) -> None:
        super().__init__(message)
        self.size = size


def _check_history_metadata(metadata: Mapping[str, Any], variant: str, size: int) -> None:
    """The metadata's ``history_length`` (if any) is the one the policy's observation space has."""
    design = design_flag(metadata, variant)
    errors = error_history_of(metadata, variant)
    recorded = metadata.get("history_length")
    if recorded is None:
        return
    if variant != HISTORY:
        raise ValueError(f"the metadata records history_length={recorded!r} for an observation={variant!r} policy")
    length = _commands_in(size, design, errors)
    if not is_number(recorded) or recorded != length:
        other = _commands_in(size, not design, errors)
        hint = (
            f" with the {DESIGN_SIZE} design constants; without them it would be {other}"
            if design
            else f" without design constants; with them (design_context) it would be {other}"
        )
        raise ValueError(
            f"the metadata records history_length={recorded!r} but the policy's observation space has {size} values "
            f"(history length {length}{hint})"
        )


class ZipCheck(NamedTuple):
    """What :func:`inspect_zip` found in a zip, checked."""

    algorithm: Algorithm
    observation: str
    guard: bool
    metadata: dict[str, Any] | None
    u_max: float
    size: int


def inspect_zip(
    zip_path: Path, observation: Any = None, guard: Any = None, u_max: Any = None, design_context: Any = None
) -> ZipCheck:
    """Check a zip before its model is built (the arguments as :meth:`agents.policy.PolicyAgent.load`'s).

    Args:
        zip_path: The SB3 zip.
        observation: The variant, or None for the metadata's.
        guard: The wheel-limit guard, or None for the metadata's (off without metadata).
        u_max: The env's u_max in m/s, or None for the metadata's (else :data:`DEFAULT_U_MAX`).
        design_context: Whether a history policy also observes the design constants, or None
            for the metadata's.

    Returns:
        The algorithm, variant, guard, metadata (None for a plain zip; with ``design_context``
        when it was passed), u_max and observation size.

    Raises:
        FileNotFoundError: No file at ``zip_path``.
        ValueError: One message naming what does not match (the module docstring).
    """
    raw, metadata = read_zip(zip_path)
    algorithm = _check_algorithm(_algorithm_of_data(raw))
    recorded = metadata or {}
    env_id = recorded.get("env_id", ENV_ID)
    if env_id != ENV_ID:
        raise ValueError(f"the policy was trained on {env_id!r}, not {ENV_ID}")
    if u_max is None:
        limit = positive_float("the metadata's u_max", recorded.get("u_max", DEFAULT_U_MAX))
    else:
        limit = positive_float("u_max", u_max)
    obs_space, act_space = spaces_of_data(raw)
    size = observation_size(obs_space)
    action_scale_of(act_space, limit)
    variant = _resolve_observation(observation, metadata, size)
    if design_context is not None:
        metadata = {**recorded, "design_context": boolean("design_context", design_context)}
    elif (
        variant == HISTORY
        and "design_context" not in recorded
        and "history_length" not in recorded
        and size - _EXTENDED_SIZE - DESIGN_SIZE >= 1
    ):
        raise UnrecordedDesignError(
            f"its {size} observation values fit 'extended+history' with {size - _EXTENDED_SIZE} commands, or with "
            f"{size - _EXTENDED_SIZE - DESIGN_SIZE} commands and the {DESIGN_SIZE} design constants, and the zip "
            "records neither history_length nor design_context: pass design_context=False or design_context=True",
            size,
        )
    if metadata is not None:
        _check_history_metadata(metadata, variant, size)
    if guard is None:
        use_guard = boolean("the metadata's guard", (metadata or {}).get("guard", False))
    else:
        use_guard = boolean("guard", guard)
    return ZipCheck(algorithm, variant, use_guard, metadata, limit, size)


def history_spec(zip_path: str | Path, observation: Any = None, design_context: Any = None) -> tuple[int, bool, int]:
    """D, the design flag and K of a zip's policy, read as :meth:`agents.policy.PolicyAgent.load` reads them.

    Nothing is built (no torch model): a harness can make the env before loading the agent.

    Args:
        zip_path: The SB3 zip.
        observation: The variant, or None for the metadata's (else the observation space's).
        design_context: Whether a history policy also observes the design constants, or None
            for the metadata's.

    Returns:
        ``(history_length, design_context, error_history)``; ``(0, False, 0)`` for the other variants.

    Raises:
        ValueError: What :meth:`agents.policy.PolicyAgent.load` would refuse, naming the zip.
    """
    path = Path(zip_path)
    try:
        checked = inspect_zip(path, observation, design_context=design_context)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e
    if checked.observation != HISTORY:
        return 0, False, 0
    design = design_flag(checked.metadata, checked.observation)
    errors = error_history_of(checked.metadata, checked.observation)
    return history_length(checked.size, design, errors), design, errors
