"""Trained Stable-Baselines3 policies as agents: ``PolicyAgent.load("models/ppo_omr.zip")``.

The zip is an ordinary SB3 PPO save (``PPO.load`` reads it) with one extra member,
``omr_gym.json``: the observation variant the policy was trained on (``"errors"``,
``"extended"`` or ``"extended+history"``, with its history length), whether it acts through
the wheel-limit guard, the algorithm, u_max, the perturbation it was trained under and the
training arguments (:func:`save_policy` writes it).  Callers build the env with
``agent.make_env(...)`` (or ``observation=agent.env_observation`` and ``agent.wrap_env``;
``agent.check_env(env)`` says when they did not).

A ``"extended+history"`` policy with history length D observes the extended observation
followed by the last D commands sent (:class:`omr_gym.history.CommandHistory`): for a plant
delay d <= D the last d of them are in flight.  It was trained over several delays
(domain randomisation), so its env may have any delay up to D (a longer one runs with a
UserWarning: the policy then sees only the last D commands in flight, outside what it was
trained for, as a robustness sweep asks); :meth:`PolicyAgent.wrap_env`
adds the history to an ``"extended"`` env, and an env whose own ``"extended+history"``
holds exactly D commands (delay D) is accepted as it is.  A policy whose metadata records
``design_context`` also observes the plant's three design constants after the commands
(delay, motor time constant, battery sag range: :func:`omr_gym.history.design_values`);
its env is always ``CommandHistory(env, D, design=True)``.

Before the model is built, :meth:`PolicyAgent.load` reads the zip's SB3 ``data`` member and
refuses, with one ``ValueError`` naming the mismatch, an algorithm it cannot run (see
:data:`ALGORITHMS`), an observation space that is not a 1-D Box of 3 (``"errors"``), 10
(``"extended"``) or 10 + D (``"extended+history"``, 1 <= D <= 20, D the metadata's
``history_length`` when it records one; 13 + D with ``design_context``) values, and an action space that is not
``Box(0, u_max, (1,))``.  A plain
SB3 zip (a ``CheckpointCallback`` checkpoint) has no ``omr_gym.json``; load it with
``PolicyAgent.load(path, observation=...)``.  The zip cannot record observation
normalisation (``VecNormalize``): a policy trained behind it acts on other inputs.

Acting is deterministic: the Gaussian policy's mean action, clipped to [0, u_max].  The
forward pass runs in NumPy on weights copied out of the torch policy (the same MLP; they
agree to float32 round-off, checked when the agent is built), because a torch call costs
far more than the network itself for one observation.

The guard (on by default when the model's metadata says so) is
:func:`omr_gym.guard.guard_speed`: u_R = min(action, (1 - GUARD_MARGIN) x the largest
feasible u_R at the current state, ``info["max_feasible_speed"]``), so that the commanded
wheels stay within q_max also after the float32 cast of the action.  The MPC expert applies
the same last guard to its own solution.  ``guard=False`` gives the raw network, which is
trained to respect the wheel limit by itself (labels kept a margin inside it,
docs/training.md), so that the guard is a safety net and not what meets the limit.
"""

from __future__ import annotations

import json
import math
import numbers
import os
import tempfile
import warnings
import zipfile
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import spaces

from omr_gym import ENV_ID
from omr_gym.backend import MATH
from omr_gym.guard import guard_speed
from omr_gym.history import DESIGN_SIZE, CommandHistory
from omr_gym.perturbation import MAX_DELAY_STEPS
from omr_gym.rollout import check_action_space

__all__ = [
    "ALGORITHMS",
    "DEFAULT_U_MAX",
    "HISTORY",
    "METADATA_NAME",
    "OBSERVATION_SIZES",
    "Algorithm",
    "PolicyAgent",
    "forward",
    "history_spec",
    "numpy_mlp",
    "read_metadata",
    "save_policy",
    "write_metadata",
]

METADATA_NAME = "omr_gym.json"

#: The fixed-size observation variants of ``OMRPathFollow-v0`` and their sizes.
OBSERVATION_SIZES: dict[str, int] = {"errors": 3, "extended": 10}

#: The variant that appends the last D commands sent to the extended observation (10 + D values).
HISTORY = "extended+history"

_VARIANTS = (*OBSERVATION_SIZES, HISTORY)
_EXTENDED_SIZE = OBSERVATION_SIZES["extended"]

#: The env's default u_max in m/s, assumed when the metadata does not record one.
DEFAULT_U_MAX = 0.4

#: (weight, bias, activation) of one layer of the NumPy forward pass.
Layer = tuple[np.ndarray, np.ndarray, str]

_GUARD_KEY = "max_feasible_speed"


# --------------------------------------------------------------------------- metadata


def write_metadata(zip_path: str | Path, metadata: dict[str, Any]) -> None:
    """Add (or replace) the ``omr_gym.json`` member of an SB3 zip, atomically.

    Args:
        zip_path: The SB3 zip, rewritten in place.
        metadata: JSON-serialisable metadata (other values are written with ``str``).
    """
    zip_path = Path(zip_path)
    with zipfile.ZipFile(zip_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist() if name != METADATA_NAME}
    text = json.dumps(metadata, indent=2, sort_keys=True, default=str)

    def fill(tmp: Path) -> None:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name, data in members.items():
                archive.writestr(name, data)
            archive.writestr(METADATA_NAME, text)

    _replace_atomically(zip_path, fill)


def read_metadata(zip_path: str | Path) -> dict[str, Any]:
    """The ``omr_gym.json`` member of an SB3 zip.

    Args:
        zip_path: The SB3 zip.

    Returns:
        The metadata as a dict.

    Raises:
        FileNotFoundError: There is no file at ``zip_path``.
        ValueError: The file is not a zip, has no ``omr_gym.json`` or holds no JSON object.
    """
    metadata = _read_zip(Path(zip_path))[1]
    if metadata is None:
        raise ValueError(f"{zip_path} has no {METADATA_NAME}: save models with agents.policy.save_policy")
    return metadata


def save_policy(model: Any, zip_path: str | Path, observation: str, guard: bool, **metadata: Any) -> Path:
    """``model.save`` plus the ``omr_gym.json`` member that :meth:`PolicyAgent.load` reads.

    The model is saved and stamped under a unique temporary name in the destination folder,
    then moved onto ``zip_path`` in one step, so a reader never sees a half-written zip.

    Args:
        model: The SB3 model (an algorithm of :data:`ALGORITHMS`).
        zip_path: Where to write the zip (``.zip`` is not appended; the folder is created).
        observation: The env's observation variant, ``"errors"``, ``"extended"`` or
            ``"extended+history"`` (its history length D, from the model's observation space,
            is recorded as ``history_length``).
        guard: Whether :class:`PolicyAgent` applies the wheel-limit guard by default.
        **metadata: More JSON-serialisable entries (training arguments, stage, timesteps,
            ``perturbation``: what the policy was trained under, ...).

    Returns:
        ``zip_path`` as a Path.

    Raises:
        ValueError: A bad ``observation`` or ``guard``, a model whose spaces do not fit the
            env's (as in :meth:`PolicyAgent.load`), or an entry of ``metadata`` that contradicts
            the recorded ``env_id``, ``algorithm``, ``u_max`` or ``history_length``.
    """
    _check_variant(observation, "observation")
    _check_bool(guard, "guard")
    _check_model_spaces(model, observation)
    full = {**metadata, **_stamp(model, metadata, observation), "observation": observation, "guard": guard}
    zip_path = Path(zip_path)
    zip_path.parent.mkdir(parents=True, exist_ok=True)

    def fill(tmp: Path) -> None:
        model.save(str(tmp))
        write_metadata(tmp, full)

    _replace_atomically(zip_path, fill)
    return zip_path


def _stamp(model: Any, metadata: Mapping[str, Any], observation: str) -> dict[str, Any]:
    """The entries save_policy records from the model; ValueError if ``metadata`` contradicts one."""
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
        design = _design_flag(metadata, observation)
        stamp["history_length"] = _history_length(_observation_size(model.observation_space), design)
    for key, value in stamp.items():
        if key in metadata and metadata[key] != value:
            raise ValueError(f"save_policy records {key}={value!r} from the model; got {key}={metadata[key]!r}")
    return stamp


def _check_model_spaces(model: Any, observation: str) -> None:
    """Refuse a model that does not observe ``observation`` or act on u_R in [0, u_max]."""
    size = _observation_size(model.observation_space)
    if not _fits(observation, size):
        raise ValueError(
            f"observation={observation!r} takes {_size_text(observation)} values but the policy's "
            f"observation space has {size}: pass observation={_variant_of_size(size)!r}"
        )
    space = model.action_space
    u_max = float(space.high.reshape(-1)[0]) if hasattr(space, "high") else DEFAULT_U_MAX
    _check_action_space(space, u_max, hint="(u_R in m/s, from 0)")


def _replace_atomically(target: Path, fill: Callable[[Path], None]) -> None:
    """``fill`` a unique ``.zip`` temporary file beside ``target``, then ``os.replace`` it there."""
    fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}.", suffix=".zip")
    os.close(fd)
    tmp = Path(name)
    try:
        fill(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp's 0600 would make the model private
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def _read_zip(zip_path: Path) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """The SB3 ``data`` member (raw JSON, nothing unpickled) and the metadata (None if absent)."""
    if not zip_path.is_file():
        raise FileNotFoundError(f"no model file at {zip_path}")
    try:
        with zipfile.ZipFile(zip_path) as archive:
            names = archive.namelist()
            data = archive.read("data") if "data" in names else None
            meta = archive.read(METADATA_NAME) if METADATA_NAME in names else None
    except zipfile.BadZipFile as e:
        raise ValueError(f"{zip_path} is not a zip file (an SB3 save)") from e
    if data is None:
        raise ValueError(f"{zip_path} has no 'data' member: it is not a Stable-Baselines3 save")
    raw, metadata = json.loads(data), None if meta is None else json.loads(meta)
    for name, value in (("data", raw), (METADATA_NAME, metadata)):
        if value is not None and not isinstance(value, dict):
            raise ValueError(f"the {name} member of {zip_path} is not a JSON object")
    return raw, metadata


# --------------------------------------------------------------------------- algorithms


def numpy_mlp(policy: Any) -> list[Layer]:
    """(weight, bias, activation) layers of an SB3 ActorCriticPolicy's mean action, in float64.

    Args:
        policy: The ``model.policy`` of a PPO (an ``ActorCriticPolicy`` with an MLP extractor).

    Returns:
        The layers for :func:`forward`.

    Raises:
        ValueError: A layer other than Linear, Tanh or ReLU.
    """
    return sequential_layers([*policy.mlp_extractor.policy_net, policy.action_net])


def sequential_layers(modules: Iterable[Any]) -> list[Layer]:
    """(weight, bias, activation) layers of a chain of torch Linear, Tanh and ReLU modules.

    Args:
        modules: The modules in the order they are applied; an activation follows a Linear.

    Returns:
        The layers for :func:`forward`, in float64.

    Raises:
        ValueError: Another module, or an activation that does not follow a Linear.
    """
    import torch.nn as nn  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass

    layers: list[Layer] = []
    for module in modules:
        if isinstance(module, nn.Linear):
            weight = module.weight.detach().cpu().numpy().astype(float)
            layers.append((weight, module.bias.detach().cpu().numpy().astype(float), "linear"))
        elif isinstance(module, (nn.Tanh, nn.ReLU)) and layers and layers[-1][2] == "linear":
            w, b, _ = layers[-1]
            layers[-1] = (w, b, "tanh" if isinstance(module, nn.Tanh) else "relu")
        else:
            raise ValueError(f"unsupported layer {module!r} in the policy network")
    return layers


def forward(layers: list[Layer], observation: np.ndarray) -> np.ndarray:
    """The MLP's output for one observation (n,) or a batch (B, n).

    Args:
        layers: From :func:`numpy_mlp` (or :attr:`Algorithm.layers`).
        observation: The input, unchecked (:meth:`PolicyAgent.action` checks it).

    Returns:
        The output layer's values, shape (1,) or (B, 1) for a u_R policy.
    """
    h = observation
    for w, b, act in layers:
        h = h @ w.T + b
        if act == "tanh":
            h = np.tanh(h)
        elif act == "relu":
            h = np.maximum(h, 0.0)
    return h


def _load_ppo(zip_path: Path) -> Any:
    from stable_baselines3 import (
        PPO,  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass
    )

    return PPO.load(str(zip_path), device="cpu")


def _ppo_layers(model: Any) -> list[Layer]:
    """:func:`numpy_mlp` of a PPO policy whose mean action is its MLP's output, nothing more."""
    policy = model.policy
    if policy.squash_output:
        raise ValueError("a policy with squash_output=True is not supported (its action is a rescaled tanh)")
    _check_flatten(policy.pi_features_extractor)
    return numpy_mlp(policy)


def _ppo_reference(model: Any, observations: np.ndarray) -> np.ndarray:
    """The torch policy's deterministic (unclipped) action, to check the NumPy copy against."""
    import torch  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass

    with torch.no_grad():
        obs = torch.as_tensor(observations, dtype=torch.float32)
        return model.policy.get_distribution(obs).get_actions(deterministic=True).cpu().numpy()


def _check_flatten(extractor: Any) -> None:
    from stable_baselines3.common.torch_layers import (
        FlattenExtractor,  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass
    )

    if not isinstance(extractor, FlattenExtractor):
        raise ValueError(f"the features extractor {type(extractor).__name__} is not supported")


def _load_sac(zip_path: Path) -> Any:
    from stable_baselines3 import (
        SAC,  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass
    )

    return SAC.load(str(zip_path), device="cpu", custom_objects=_INFERENCE_ONLY)


def _load_td3(zip_path: Path) -> Any:
    from stable_baselines3 import (
        TD3,  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass
    )

    return TD3.load(str(zip_path), device="cpu", custom_objects=_INFERENCE_ONLY)


#: What an off-policy zip is loaded with: its schedules are not needed to act (and may be
#: closures of the library that trained it, as rl-zoo3's are).
_INFERENCE_ONLY = {"learning_rate": 0.0, "lr_schedule": lambda _: 0.0}


def _sac_layers(model: Any) -> list[Layer]:
    """The SAC actor's deterministic action tanh(mu(latent_pi(obs))), in [-1, 1]."""
    actor = model.policy.actor
    if actor.use_sde:
        raise ValueError("a SAC policy with use_sde=True is not supported (its mean is clipped by a Hardtanh)")
    _check_flatten(actor.features_extractor)
    layers = sequential_layers([*actor.latent_pi, actor.mu])
    w, b, act = layers[-1]
    if act != "linear":
        raise ValueError("the SAC actor's mean layer is not linear")
    layers[-1] = (w, b, "tanh")
    return layers


def _td3_layers(model: Any) -> list[Layer]:
    """The TD3 actor ``mu`` (an MLP ending in tanh), in [-1, 1]."""
    actor = model.policy.actor
    _check_flatten(actor.features_extractor)
    layers = sequential_layers(actor.mu)
    if layers[-1][2] != "tanh":
        raise ValueError("the TD3 actor does not end in tanh")
    return layers


def _squashed_reference(model: Any, observations: np.ndarray) -> np.ndarray:
    """The off-policy actor's deterministic action in [-1, 1], before the rescale to the action space."""
    import torch  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass

    with torch.no_grad():
        obs = torch.as_tensor(observations, dtype=torch.float32)
        return model.policy._predict(obs, deterministic=True).cpu().numpy()


@dataclass(frozen=True)
class Algorithm:
    """How :class:`PolicyAgent` runs one SB3 algorithm's policy.

    Attributes:
        load: Zip path -> the model on the CPU.
        layers: Model -> NumPy layers of the deterministic action (before the clip to the
            action space), for :func:`forward`.
        reference: (model, observations (B, n)) -> the library's own deterministic actions
            (B, 1), which the NumPy layers must reproduce.
        squashed: The layers end in tanh and their output a in [-1, 1] maps affinely onto the
            action space, low + (a + 1) (high - low) / 2, as SB3 does for SAC and TD3; else
            the output is the action itself, clipped to the space (PPO).
    """

    load: Callable[[Path], Any]
    layers: Callable[[Any], list[Layer]]
    reference: Callable[[Any, np.ndarray], np.ndarray]
    squashed: bool = False


#: The algorithms :class:`PolicyAgent` runs, by SB3 class name.
ALGORITHMS: dict[str, Algorithm] = {
    "PPO": Algorithm(load=_load_ppo, layers=_ppo_layers, reference=_ppo_reference),
    "SAC": Algorithm(load=_load_sac, layers=_sac_layers, reference=_squashed_reference, squashed=True),
    "TD3": Algorithm(load=_load_td3, layers=_td3_layers, reference=_squashed_reference, squashed=True),
}

#: Algorithms told apart by their policy's module (``stable_baselines3.sac.policies``, ...).
_POLICY_PACKAGES = {"recurrent": "RecurrentPPO", "maskable": "MaskablePPO"}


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


def _algorithm_of_model(model: Any) -> str:
    """The :data:`ALGORITHMS` key ``model`` is an instance of (by class name), or its class name."""
    names = [cls.__name__ for cls in type(model).__mro__]
    return next((name for name in names if name in ALGORITHMS), names[0])


def _check_algorithm(name: str) -> Algorithm:
    if name not in ALGORITHMS:
        supported = ", ".join(sorted(ALGORITHMS))
        raise ValueError(f"unsupported algorithm {name}: PolicyAgent supports {supported}")
    return ALGORITHMS[name]


# --------------------------------------------------------------------------- validation


def _is_number(value: Any) -> bool:
    """A real number and not a bool (``True`` is an int to Python, not a speed)."""
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _check_bool(value: Any, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def _check_variant(value: Any, name: str) -> str:
    if not isinstance(value, str) or value not in _VARIANTS:
        raise ValueError(f"{name} must be 'errors', 'extended' or 'extended+history', got {value!r}")
    return value


def _check_u_max(value: Any, name: str) -> float:
    if not _is_number(value) or not math.isfinite(float(value)) or float(value) <= 0.0:
        raise ValueError(f"{name} must be a finite positive number of m/s, got {value!r}")
    return float(value)


def _spaces_of_data(raw: Mapping[str, Any]) -> tuple[Any, Any]:
    """The observation and action spaces stored in a zip's ``data`` (unpickled, as SB3 does)."""
    from stable_baselines3.common.save_util import (
        json_to_data,  # torch/SB3: only loading or saving a model needs them, not the NumPy forward pass
    )

    keys = ("observation_space", "action_space")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spaces = json_to_data(json.dumps({key: raw[key] for key in keys if key in raw}))
    except Exception as e:  # e.g. a space class from a package that is not installed
        raise ValueError(f"cannot read the spaces stored in the zip: {e}") from e
    missing = [key for key in keys if key not in spaces]
    if missing:
        raise ValueError(f"cannot read the {' and '.join(missing)} stored in the zip")
    return spaces["observation_space"], spaces["action_space"]


#: The largest ``"extended+history"`` observation: D = MAX_DELAY_STEPS commands and the design constants.
_HISTORY_MAX = _EXTENDED_SIZE + MAX_DELAY_STEPS + DESIGN_SIZE
_SIZES_TEXT = f"3 ('errors'), 10 ('extended') or 11 to {_HISTORY_MAX} ('extended+history')"


def _observation_size(space: Any) -> int:
    """The size of a 1-D Box observation space of 3, 10 or 10 + D values, or ValueError naming it."""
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


def _history_length(size: int, design: bool) -> int:
    """D of an ``"extended+history"`` policy observing ``size`` values, or ValueError."""
    length = size - _EXTENDED_SIZE - (DESIGN_SIZE if design else 0)
    if not 1 <= length <= MAX_DELAY_STEPS:
        extra = f" and the {DESIGN_SIZE} design constants" if design else ""
        raise ValueError(
            f"an 'extended+history' policy observes the 10 extended values, 1 to {MAX_DELAY_STEPS} commands{extra}; "
            f"its observation space has {size} values"
        )
    return length


def _design_flag(metadata: Mapping[str, Any] | None, variant: str) -> bool:
    """The metadata's ``design_context`` (False if absent), or ValueError if it is not a boolean or not a history."""
    flag = (metadata or {}).get("design_context", False)
    if not isinstance(flag, bool):
        raise ValueError(f"the metadata's design_context must be true or false, got {flag!r}")
    if flag and variant != HISTORY:
        raise ValueError(f"the metadata records design_context for an observation={variant!r} policy")
    return flag


_U_MAX_HINT = f"(u_max from the metadata, {DEFAULT_U_MAX} if it has none; pass u_max= for another env)"


def _check_action_space(space: Any, u_max: float, source: str = "the policy's", hint: str = _U_MAX_HINT) -> str:
    """The action scale of ``Box(0, u_max, (1,))`` (``"physical"``) or ``Box(-1, 1, (1,))`` (``"unit"``).

    Float32 round-off is allowed; any other space is refused with a ValueError.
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


def _variant_of_size(size: int) -> str:
    return next((name for name, n in OBSERVATION_SIZES.items() if n == size), HISTORY)


def _resolve_observation(explicit: Any, metadata: Mapping[str, Any] | None, size: int) -> str:
    """The observation variant: passed, else the metadata's (else the size's), checked against the size."""
    if explicit is None and metadata is None:
        raise ValueError(
            f"no {METADATA_NAME} (a plain SB3 save, such as a CheckpointCallback checkpoint), so "
            f"its observation variant and guard are not recorded; its observation space has {size} values: load it "
            f"with PolicyAgent.load(path, observation={_variant_of_size(size)!r}) (add guard=True for the wheel-limit "
            f"guard; it is off by default)"
        )
    if explicit is not None:
        variant, source = _check_variant(explicit, "observation"), "observation="
    elif metadata is not None and metadata.get("observation") is not None:
        variant, source = _check_variant(metadata["observation"], f"the {METADATA_NAME} observation"), "the metadata"
    else:
        return _variant_of_size(size)
    if not _fits(variant, size):
        raise ValueError(
            f"{source} says observation={variant!r} ({_size_text(variant)} values) but the policy's "
            f"observation space has {size}: pass observation={_variant_of_size(size)!r}"
        )
    return variant


def _check_history_metadata(metadata: Mapping[str, Any], variant: str, size: int) -> None:
    """The metadata's ``history_length`` (if any) is the one the policy's observation space has."""
    design = _design_flag(metadata, variant)
    recorded = metadata.get("history_length")
    if recorded is None:
        return
    if variant != HISTORY:
        raise ValueError(f"the metadata records history_length={recorded!r} for an observation={variant!r} policy")
    length = size - _EXTENDED_SIZE - (DESIGN_SIZE if design else 0)
    if not _is_number(recorded) or recorded != length:
        other = size - _EXTENDED_SIZE - (0 if design else DESIGN_SIZE)
        hint = (
            f" with the {DESIGN_SIZE} design constants; without them it would be {other}"
            if design
            else f" without design constants; with them (design_context) it would be {other}"
        )
        raise ValueError(
            f"the metadata records history_length={recorded!r} but the policy's observation space has {size} values "
            f"(history length {length}{hint})"
        )


def _check_metadata(metadata: Mapping[str, Any]) -> None:
    env_id = metadata.get("env_id", ENV_ID)
    if env_id != ENV_ID:
        raise ValueError(f"the policy was trained on {env_id!r}, not {ENV_ID}")


def _guard_limit(info: Any) -> float:
    """``info["max_feasible_speed"]`` as a float, or ValueError unless it is a finite positive number."""
    if not isinstance(info, Mapping) or _GUARD_KEY not in info:
        raise ValueError(f'the guard needs info["{_GUARD_KEY}"] (the info of {ENV_ID}); it is missing')
    limit = info[_GUARD_KEY]
    if not _is_number(limit) or not math.isfinite(float(limit)) or float(limit) <= 0.0:
        raise ValueError(f'info["{_GUARD_KEY}"] must be a finite positive number of m/s, got {limit!r}')
    return float(limit)


def _inspect(
    zip_path: Path, observation: Any, guard: Any, u_max: Any, design_context: Any = None
) -> tuple[Algorithm, str, bool, dict[str, Any] | None, float]:
    """Check a zip before its model is built: (algorithm, observation, guard, metadata, u_max)."""
    raw, metadata = _read_zip(zip_path)
    algorithm = _check_algorithm(_algorithm_of_data(raw))
    if metadata is not None:
        _check_metadata(metadata)
    recorded = (metadata or {}).get("u_max", DEFAULT_U_MAX)
    limit = _check_u_max(recorded if u_max is None else u_max, "u_max" if u_max is not None else "the metadata's u_max")
    obs_space, act_space = _spaces_of_data(raw)
    size = _observation_size(obs_space)
    _check_action_space(act_space, limit)
    variant = _resolve_observation(observation, metadata, size)
    recorded_keys = metadata or {}
    if design_context is not None:
        _check_bool(design_context, "design_context")
        metadata = {**recorded_keys, "design_context": design_context}
    elif (
        variant == HISTORY
        and "design_context" not in recorded_keys
        and "history_length" not in recorded_keys
        and size - _EXTENDED_SIZE - DESIGN_SIZE >= 1
    ):
        raise ValueError(
            f"its {size} observation values fit 'extended+history' with {size - _EXTENDED_SIZE} commands, or with "
            f"{size - _EXTENDED_SIZE - DESIGN_SIZE} commands and the {DESIGN_SIZE} design constants, and the zip "
            "records neither history_length nor design_context: pass design_context=False or design_context=True"
        )
    if metadata is not None:
        _check_history_metadata(metadata, variant, size)
    recorded_guard = (metadata or {}).get("guard", False)
    use_guard = _check_bool(
        recorded_guard if guard is None else guard, "guard" if guard is not None else "the metadata's guard"
    )
    return algorithm, variant, use_guard, metadata, limit


def history_spec(zip_path: str | Path) -> tuple[int, bool]:
    """D and the design flag of a zip's policy, read as :meth:`PolicyAgent.load` reads them.

    Nothing is built (no torch model): a harness can make the env before loading the agent.

    Returns:
        ``(history_length, design_context)``; ``(0, False)`` for the other variants.

    Raises:
        ValueError: what :meth:`PolicyAgent.load` would refuse, naming the zip.
    """
    path = Path(zip_path)
    try:
        _, variant, _, metadata, _ = _inspect(path, None, None, None)
        size = _observation_size(_spaces_of_data(_read_zip(path)[0])[0])
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from e
    if variant != HISTORY:
        return 0, False
    design = _design_flag(metadata, variant)
    return _history_length(size, design), design


def _first_sub_env(env: Any) -> Any:
    """The first sub-env of a Gymnasium or SB3 vector env (through their wrappers), or None."""
    seen = 0
    while env is not None and seen < 64:
        envs = getattr(env, "envs", None)
        if isinstance(envs, list | tuple) and envs:
            return envs[0]
        env = getattr(env, "venv", None) or getattr(env, "env", None)
        seen += 1
    return None


# --------------------------------------------------------------------------- the agent


class PolicyAgent:
    """A trained policy choosing u_R in m/s from the observation (see the module docstring).

    Attributes:
        model: The SB3 model.
        observation: The env's observation variant the policy takes, ``"errors"``, ``"extended"``
            or ``"extended+history"``.
        history_length: D, the commands sent that an ``"extended+history"`` policy observes
            (0 for the other variants).
        design_context: Whether it also observes the plant's design constants (the
            metadata's ``design_context``).
        guard: Whether :meth:`act` applies the wheel-limit guard.
        metadata: The zip's ``omr_gym.json`` (empty for a plain SB3 zip or a live model).
        u_min: Lower bound of the action, m/s (0).
        u_max: Upper bound of the action, m/s.
        action_scale: The policy's action space, ``"physical"`` (u_R in [0, u_max] m/s) or
            ``"unit"`` ([-1, 1] onto [0, u_max]); :meth:`act` returns u_R in m/s either way, and
            :func:`omr_gym.rollout` maps it onto the env's action whatever that env's scale.
    """

    def __init__(
        self,
        model: Any,
        observation: str = "errors",
        guard: bool = False,
        metadata: dict[str, Any] | None = None,
        *,
        u_max: float | None = None,
    ) -> None:
        """Wrap a live SB3 model.

        Args:
            model: An SB3 model of an algorithm in :data:`ALGORITHMS`.
            observation: The observation variant it was trained on.
            guard: Whether :meth:`act` applies the wheel-limit guard.
            metadata: The zip's metadata, kept on the agent (its ``u_max`` is checked).
            u_max: The env's u_max in m/s; default the metadata's, else :data:`DEFAULT_U_MAX`.

        Raises:
            ValueError: An unsupported algorithm, spaces that do not fit the env, a bad
                argument, or a NumPy copy of the network that disagrees with the library's.
        """
        self.metadata = dict(metadata or {})
        algorithm = _check_algorithm(_algorithm_of_model(model))
        if u_max is None:
            u_max = self.metadata.get("u_max", DEFAULT_U_MAX)
        self.u_max = _check_u_max(u_max, "u_max")
        self.u_min = 0.0
        self.observation = _check_variant(observation, "observation")
        _check_model_spaces(model, self.observation)
        self.action_scale = _check_action_space(model.action_space, self.u_max)
        self._n_obs = _observation_size(model.observation_space)
        self.design_context = _design_flag(self.metadata, self.observation)
        self.history_length = _history_length(self._n_obs, self.design_context) if self.observation == HISTORY else 0
        self.guard = _check_bool(guard, "guard")
        self.model = model
        self._squashed = algorithm.squashed
        self._low = float(model.action_space.low[0])
        self._high = float(model.action_space.high[0])
        self._layers = algorithm.layers(model)
        self._check_layers(algorithm)

    def _check_layers(self, algorithm: Algorithm) -> None:
        """The NumPy layers are finite and reproduce the library's deterministic action."""
        if not all(np.all(np.isfinite(w)) and np.all(np.isfinite(b)) for w, b, _ in self._layers):
            raise ValueError("the policy's weights are not all finite")
        space = self.model.observation_space  # probe the whole box the env observes
        low, high = np.maximum(space.low, -10.0), np.minimum(space.high, 10.0)
        probe = np.random.default_rng(0).uniform(low, high, (8, self._n_obs))
        ours = forward(self._layers, probe).reshape(8, -1)
        theirs = np.asarray(algorithm.reference(self.model, probe), dtype=float).reshape(8, -1)
        if ours.shape != theirs.shape or not np.allclose(ours, theirs, rtol=1e-4, atol=1e-5):
            raise ValueError(
                "the NumPy copy of the policy network does not reproduce the library's deterministic actions"
            )

    @classmethod
    def load(
        cls,
        zip_path: str | Path,
        guard: bool | None = None,
        *,
        observation: str | None = None,
        u_max: float | None = None,
        env: Any = None,
        design_context: bool | None = None,
    ) -> PolicyAgent:
        """Load an SB3 zip saved by :func:`save_policy`, or a plain SB3 save with ``observation=``.

        The zip's algorithm and spaces are checked before the model is built.

        Args:
            zip_path: The zip.
            guard: Apply the wheel-limit guard; None takes the metadata's choice (off for a plain zip).
            observation: ``"errors"``, ``"extended"`` or ``"extended+history"``; None takes the
                metadata's (required for a plain zip, whose variant is not recorded).
            u_max: The env's u_max in m/s; None takes the metadata's, else :data:`DEFAULT_U_MAX`.
            env: If given, :meth:`check_env` checks the policy against it.
            design_context: Whether an ``"extended+history"`` policy also observes the design
                constants; None takes the metadata's (False if it has none). A plain zip
                whose size fits both readings must say.

        Returns:
            The agent.

        Raises:
            FileNotFoundError: No file at ``zip_path``.
            ValueError: One message naming what does not match (module docstring).
        """
        zip_path = Path(zip_path)
        try:
            checked = _inspect(zip_path, observation, guard, u_max, design_context)
            algorithm, variant, use_guard, metadata, limit = checked
        except ValueError as e:
            raise ValueError(f"{zip_path}: {e}") from e
        agent = cls(algorithm.load(zip_path), variant, use_guard, metadata, u_max=limit)
        if env is not None:
            agent.check_env(env)
        return agent

    @property
    def perturbation(self) -> Any:
        """The perturbation the policy was trained under (the metadata's ``perturbation``), or None."""
        return self.metadata.get("perturbation")

    @property
    def env_observation(self) -> str:
        """The ``observation=`` to build the env with; :meth:`wrap_env` then adds the history."""
        return "extended" if self.observation == HISTORY else self.observation

    def wrap_env(self, env: Any) -> Any:
        """``env`` (built with ``observation=agent.env_observation``) as the policy observes it.

        An ``"extended+history"`` policy gets :class:`omr_gym.history.CommandHistory` with its
        history length D (a delay over D warns); other policies take ``env`` as it is.

        Raises:
            ValueError: The env's observation variant or delay does not fit.
        """
        if self.observation != HISTORY:
            return env
        return CommandHistory(env, self.history_length, self.design_context)

    def make_env(self, **kwargs: Any) -> Any:
        """``gym.make(ENV_ID, observation=agent.env_observation, **kwargs)`` through :meth:`wrap_env`.

        Args:
            **kwargs: The env's other arguments (``path``, ``perturbation``, ``max_episode_steps``, ...).
        """
        import gymnasium as gym

        if "observation" in kwargs:
            raise ValueError("make_env builds the env with the policy's own observation; do not pass observation=")
        return self.wrap_env(gym.make(ENV_ID, observation=self.env_observation, **kwargs))

    def check_env(self, env: Any) -> None:
        """Check that ``env`` gives the observation the policy takes and accepts its actions.

        An ``"extended+history"`` policy needs the last D commands sent: a
        :class:`~omr_gym.history.CommandHistory` of length D in the wrapper chain (any delay
        up to D), or an env whose own ``"extended+history"`` has exactly D commands (delay D).

        Args:
            env: A Gymnasium env (wrapped or not) or vector env (its single-env spaces are used).

        Raises:
            ValueError: Naming the mismatch and how to build the env instead.
        """
        obs_space = getattr(env, "single_observation_space", env.observation_space)
        act_space = getattr(env, "single_action_space", env.action_space)
        spec_id = getattr(getattr(env, "spec", None), "id", None)
        if spec_id is not None and spec_id != self.metadata.get("env_id", ENV_ID):
            raise ValueError(f"the policy was trained on {self.metadata.get('env_id', ENV_ID)}, not {spec_id}")
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise ValueError(f"the env's observation space is {obs_space}, not a 1-D Box")
        if int(obs_space.shape[0]) != self._n_obs:
            how = "agent.make_env(...)" if self.observation == HISTORY else f"observation={self.observation!r}"
            raise ValueError(
                f"the policy expects the {self.observation!r} observation ({self._n_obs} values) but the env gives "
                f"{obs_space.shape[0]}: build the env with {how}"
            )
        if self.observation == HISTORY:
            single = _first_sub_env(env) if hasattr(env, "num_envs") else env
            if single is not None:  # a vector env whose sub-envs live elsewhere: the size was checked
                self._check_history_env(single)
        if not hasattr(env, "num_envs") and hasattr(env, "unwrapped"):
            check_action_space(env)
        hint = f"(the policy's): build the env with u_max={self.u_max:g}"
        if _check_action_space(act_space, self.u_max, source="the env's", hint=hint) == "unit":
            config = getattr(getattr(env, "unwrapped", env), "config", None)
            env_u_max = getattr(config, "u_max", self.u_max)
            if not math.isclose(float(env_u_max), self.u_max, rel_tol=1e-6):
                raise ValueError(f"the env's u_max is {env_u_max:g} m/s, not {self.u_max:g} {hint}")

    def _check_history_env(self, env: Any) -> None:  # one env (check_env finds a vector env's first)
        """The env's observation ends with the last D commands sent (:meth:`check_env`)."""
        inner = env
        while inner is not None:
            if isinstance(inner, CommandHistory):
                if inner.design != self.design_context:
                    raise ValueError(
                        f"the env's CommandHistory has design={inner.design}; the policy takes "
                        f"design={self.design_context}: build the env with agent.make_env(...)"
                    )
                if inner.length != self.history_length:
                    raise ValueError(
                        f"the env's CommandHistory holds {inner.length} commands; the policy takes "
                        f"{self.history_length}"
                    )
                return
            inner = getattr(inner, "env", None)
        config = getattr(getattr(env, "unwrapped", env), "config", None)
        variant = getattr(getattr(config, "observation", None), "value", None)
        delay = getattr(getattr(config, "plant", None), "delay_steps", None)
        if self.design_context or variant != HISTORY or delay != self.history_length:
            raise ValueError(
                f"the policy observes the last {self.history_length} commands sent; the env gives "
                f"observation={variant!r} with a delay of {delay} steps: build it with agent.make_env(...) "
                f"(observation='extended' and omr_gym.history.CommandHistory(env, {self.history_length}, "
                f"design={self.design_context}))"
            )

    def reset(self) -> None:
        """Nothing to reset: the policy has no memory (the history is the env's observation)."""

    def action(self, observation: np.ndarray) -> float:
        """The deterministic action, clipped to the action space, without the guard.

        Args:
            observation: One observation of shape (n,), finite real numbers.

        Returns:
            u_R in m/s.

        Raises:
            ValueError: A wrong shape, a non-finite, boolean or non-numeric entry.
        """
        obs = self._check_observation(observation)
        out = float(forward(self._layers, obs)[0])
        if self._squashed:  # tanh's [-1, 1] onto the action space, as SB3's unscale_action
            out = self._low + 0.5 * (out + 1.0) * (self._high - self._low)
        action = min(max(out, self._low), self._high)
        if self.action_scale == "unit":
            action = (action + 1.0) * (0.5 * self.u_max)
        return min(max(action, self.u_min), self.u_max)

    def act(self, observation: np.ndarray, info: Mapping[str, Any]) -> float:
        """u_R in m/s for the env's observation and info, through the guard if it is on.

        Args:
            observation: One observation of shape (n,).
            info: The env's info; the guard reads ``info["max_feasible_speed"]``.

        Returns:
            u_R in m/s, within ``(1 - GUARD_MARGIN) * info["max_feasible_speed"]`` if guarded.

        Raises:
            ValueError: A bad observation (:meth:`action`), or with the guard on a missing or
                non-finite, non-positive or non-numeric ``info["max_feasible_speed"]``.
        """
        u = self.action(observation)
        if self.guard:
            u = float(guard_speed(u, _guard_limit(info), MATH))
        return u

    def _check_observation(self, observation: Any) -> np.ndarray:
        if isinstance(observation, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in observation):
            raise ValueError(f"the observation holds a boolean, not a number: {observation!r}")
        raw = np.asarray(observation)
        if raw.dtype.kind not in "fiu":
            raise ValueError(f"the observation must hold real numbers, got dtype {raw.dtype}")
        if raw.shape != (self._n_obs,):
            raise ValueError(
                f"the observation has shape {raw.shape}, but the {self.observation!r} policy takes ({self._n_obs},)"
            )
        obs = raw.astype(float)
        if not np.all(np.isfinite(obs)):
            raise ValueError(f"the observation is not finite: {observation!r}")
        return obs
