"""Trained Stable-Baselines3 policies as agents: ``PolicyAgent.load("models/ppo_omr.zip")``.

The zip is an ordinary SB3 PPO save (``PPO.load`` reads it) with one extra member,
``omr_gym.json``: the observation variant the policy was trained on (``"errors"`` or
``"extended"``), whether it acts through the wheel-limit guard, and the training arguments.
Callers build the env with ``observation=agent.observation``.

Acting is deterministic: the Gaussian policy's mean action, clipped to [0, u_max].  The
forward pass runs in NumPy on weights copied out of the torch policy (the same MLP; they
agree to float32 round-off), because a torch call costs far more than the network itself
for one observation.

The guard (on by default when the model's metadata says so): u_R = min(action, largest
feasible u_R at the current state), the closed form of ``info["max_feasible_speed"]``.
The MPC expert applies the same last guard to its own solution.  ``guard=False`` gives the
raw network, which is trained to respect the wheel limit by itself (labels kept a margin
inside it, ``omr_gym.training``), so that the guard is a safety net and not what meets the
limit.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["METADATA_NAME", "PolicyAgent", "numpy_mlp", "read_metadata", "write_metadata"]

METADATA_NAME = "omr_gym.json"


def write_metadata(zip_path: str | Path, metadata: dict[str, Any]) -> None:
    """Add (or replace) ``omr_gym.json`` in an SB3 zip."""
    zip_path = Path(zip_path)
    with zipfile.ZipFile(zip_path) as archive:
        members = {name: archive.read(name) for name in archive.namelist() if name != METADATA_NAME}
    tmp = zip_path.with_name(f".{zip_path.name}.tmp")
    try:  # a new archive beside the old one, then os.replace: a crash never truncates the model
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
            for name, data in members.items():
                archive.writestr(name, data)
            archive.writestr(METADATA_NAME, json.dumps(metadata, indent=2, sort_keys=True, default=str))
        os.replace(tmp, zip_path)
    finally:
        tmp.unlink(missing_ok=True)


def read_metadata(zip_path: str | Path) -> dict[str, Any]:
    """The ``omr_gym.json`` member of an SB3 zip; ``ValueError`` if it has none."""
    zip_path = Path(zip_path)
    if not zip_path.is_file():
        raise FileNotFoundError(f"no model file at {zip_path}")
    with zipfile.ZipFile(zip_path) as archive:
        if METADATA_NAME not in archive.namelist():
            raise ValueError(f"{zip_path} has no {METADATA_NAME}: save models with omr_gym.training.save_model")
        return json.loads(archive.read(METADATA_NAME))


def numpy_mlp(policy) -> list[tuple[np.ndarray, np.ndarray, str]]:
    """(weight, bias, activation) layers of an SB3 ActorCriticPolicy's mean action, in float64."""
    import torch.nn as nn

    layers: list[tuple[np.ndarray, np.ndarray, str]] = []
    for module in [*policy.mlp_extractor.policy_net, policy.action_net]:
        if isinstance(module, nn.Linear):
            layers.append((module.weight.detach().cpu().numpy().astype(float),
                           module.bias.detach().cpu().numpy().astype(float), "linear"))
        elif isinstance(module, (nn.Tanh, nn.ReLU)):
            w, b, _ = layers[-1]
            layers[-1] = (w, b, "tanh" if isinstance(module, nn.Tanh) else "relu")
        else:
            raise ValueError(f"unsupported layer {module!r} in the policy network")
    return layers


def forward(layers, observation: np.ndarray) -> np.ndarray:
    """The MLP's output for one observation (n,) or a batch (B, n)."""
    h = observation
    for w, b, act in layers:
        h = h @ w.T + b
        if act == "tanh":
            h = np.tanh(h)
        elif act == "relu":
            h = np.maximum(h, 0.0)
    return h


class PolicyAgent:
    """A trained policy choosing u_R in m/s from the observation (see the module docstring)."""

    def __init__(self, model, observation: str = "errors", guard: bool = False,
                 metadata: dict[str, Any] | None = None) -> None:
        if observation not in ("errors", "extended"):
            raise ValueError(f"observation must be 'errors' or 'extended', got {observation!r}")
        self.model = model
        self.observation = observation
        self.guard = bool(guard)
        self.metadata = dict(metadata or {})
        space = model.action_space
        self.u_min, self.u_max = float(space.low[0]), float(space.high[0])
        self._layers = numpy_mlp(model.policy)
        self._n_obs = int(model.observation_space.shape[0])

    @classmethod
    def load(cls, zip_path: str | Path, guard: bool | None = None) -> PolicyAgent:
        """Load an SB3 PPO zip saved by :func:`omr_gym.training.save_model`.

        ``guard`` None takes the choice stored with the model.
        """
        from stable_baselines3 import PPO

        metadata = read_metadata(zip_path)
        model = PPO.load(str(zip_path), device="cpu")
        use_guard = bool(metadata.get("guard", False)) if guard is None else bool(guard)
        return cls(model, metadata.get("observation", "errors"), use_guard, metadata)

    def reset(self) -> None:
        pass

    def action(self, observation: np.ndarray) -> float:
        """The deterministic action (mean, clipped to the action space) without the guard."""
        obs = np.asarray(observation, dtype=float).reshape(self._n_obs)
        return min(max(float(forward(self._layers, obs)[0]), self.u_min), self.u_max)

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        u = self.action(observation)
        if self.guard:
            limit = float(info["max_feasible_speed"])
            if math.isfinite(limit):
                u = min(u, limit)
        return u
