"""A policy network's deterministic action as a NumPy MLP, copied out of the torch policy.

A torch call costs far more than the network itself for one observation, so
:class:`agents.policy.PolicyAgent`, the DAgger learner (:class:`agents.bc.MLPAgent`) and
PPO's validation run the network in NumPy: :func:`forward` over (weight, bias, activation)
layers in float64.  The layers come from the SB3 policy of each algorithm
(:func:`ppo_layers`, :func:`sac_layers`, :func:`td3_layers`); the ``*_reference``
functions give the library's own deterministic actions, which the copy must reproduce.

torch and SB3 are imported inside the functions that read a torch module: the forward
pass itself needs neither.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

__all__ = [
    "Layer",
    "forward",
    "numpy_mlp",
    "ppo_layers",
    "ppo_reference",
    "sac_layers",
    "sequential_layers",
    "squashed_reference",
    "td3_layers",
]

#: (weight, bias, activation) of one layer of the NumPy forward pass.  The kind ``"log_errors"``
#: is :class:`agents.features.ErrorLogFeatures`: its "weight" holds the scale of each of the
#: first k inputs, which it appends as :func:`agents.features.log_errors`, and its "bias" the
#: gain on each; ``"log_magnitudes"`` is the same with ``magnitude=True``.
Layer = tuple[np.ndarray, np.ndarray, str]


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
    import torch.nn as nn  # torch/SB3: only reading a torch policy needs them, not the NumPy forward pass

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
        layers: From :func:`numpy_mlp` (or another ``*_layers`` function of this module).
        observation: The input, unchecked (:meth:`agents.policy.PolicyAgent.action` checks it).

    Returns:
        The output layer's values, shape (1,) or (B, 1) for a u_R policy.
    """
    h = observation
    for w, b, act in layers:
        if act in ("log_errors", "log_magnitudes"):
            from agents.features import log_errors  # its module imports torch only for the extractor class

            features = log_errors(h[..., : w.shape[0]], w, np, act == "log_magnitudes")
            h = np.concatenate([h, b * features], axis=-1)
            continue
        h = h @ w.T + b
        if act == "tanh":
            h = np.tanh(h)
        elif act == "relu":
            h = np.maximum(h, 0.0)
    return h


def ppo_layers(model: Any) -> list[Layer]:
    """:func:`numpy_mlp` of a PPO policy whose mean action is its MLP's output, nothing more.

    With an :class:`agents.features.ErrorLogFeatures` extractor the layers start with its
    ``"log_errors"`` layer (:data:`Layer`).

    Raises:
        ValueError: ``squash_output=True`` or a features extractor other than SB3's flatten
            and :class:`agents.features.ErrorLogFeatures`.
    """
    from agents.features import ErrorLogFeatures

    policy = model.policy
    if policy.squash_output:
        raise ValueError("a policy with squash_output=True is not supported (its action is a rescaled tanh)")
    extractor = policy.pi_features_extractor
    if isinstance(extractor, ErrorLogFeatures):
        scales = np.full(extractor.count, extractor.scale)
        kind = "log_magnitudes" if extractor.magnitude else "log_errors"
        return [(scales, np.full(extractor.count, extractor.gain), kind), *numpy_mlp(policy)]
    _check_flatten(extractor)
    return numpy_mlp(policy)


def ppo_reference(model: Any, observations: np.ndarray) -> np.ndarray:
    """The torch PPO policy's deterministic (unclipped) action, to check the NumPy copy against."""
    import torch  # torch/SB3: only reading a torch policy needs them, not the NumPy forward pass

    with torch.no_grad():
        obs = torch.as_tensor(observations, dtype=torch.float32)
        return model.policy.get_distribution(obs).get_actions(deterministic=True).cpu().numpy()


def sac_layers(model: Any) -> list[Layer]:
    """The SAC actor's deterministic action tanh(mu(latent_pi(obs))), in [-1, 1].

    Raises:
        ValueError: ``use_sde=True``, another features extractor or a non-linear mean layer.
    """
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


def td3_layers(model: Any) -> list[Layer]:
    """The TD3 actor ``mu`` (an MLP ending in tanh), in [-1, 1].

    Raises:
        ValueError: Another features extractor, or an actor that does not end in tanh.
    """
    actor = model.policy.actor
    _check_flatten(actor.features_extractor)
    layers = sequential_layers(actor.mu)
    if layers[-1][2] != "tanh":
        raise ValueError("the TD3 actor does not end in tanh")
    return layers


def squashed_reference(model: Any, observations: np.ndarray) -> np.ndarray:
    """The off-policy actor's deterministic action in [-1, 1], before the rescale to the action space."""
    import torch  # torch/SB3: only reading a torch policy needs them, not the NumPy forward pass

    with torch.no_grad():
        obs = torch.as_tensor(observations, dtype=torch.float32)
        return model.policy._predict(obs, deterministic=True).cpu().numpy()


def _check_flatten(extractor: Any) -> None:
    from stable_baselines3.common.torch_layers import (
        FlattenExtractor,  # torch/SB3: only reading a torch policy needs them, not the NumPy forward pass
    )

    if not isinstance(extractor, FlattenExtractor):
        raise ValueError(f"the features extractor {type(extractor).__name__} is not supported")
