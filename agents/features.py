"""Policy inputs that resolve the small path errors: log-scaled copies of x_e, y_e, theta_e.

Once on the path, the errors (x_e, y_e in m, theta_e in rad; the first three observation
values) are of order 1e-3 and below, while in a start transient they are of order 0.1-1.5.
An MLP on the raw observation has to tell "on the path" from "almost on the path" from a
change of a few thousandths in inputs of order one, which PPO did not learn (docs/baselines.md,
"Learning the on-path switch").  :class:`ErrorLogFeatures` is an SB3 features extractor that
passes the observation on unchanged and appends

    sign(e) * log(1 + |e| / scale)

times ``gain`` for each of its first ``count`` values e: about gain e / scale for |e| << scale,
and growing with log |e| above it, so 1e-4, 1e-3 and 1e-2 are inputs about gain log(10) apart
rather than 0.01 apart.  ``gain = 1 / log(1 + 1 / scale)`` keeps the features within
[-1, 1] for errors up to 1 m (rad), the range of the other inputs.  With ``magnitude=True``
the features are the magnitudes log(1 + |e| / scale) (the sign is in the observation
itself): "all errors small" is then one half-space of the features, which a single unit
resolves, where the signed features need a bump in each error.
The observation space of the env is unchanged (the extractor belongs to the network), so the
model zip is a policy of the usual ``"extended"`` (or ``"errors"``) observation.

Use it from an rl-zoo3 recipe's ``policy_kwargs`` (rl-zoo3 and :func:`omr_gym.hyperparams.sb3`
evaluate that string with ``importlib`` in scope)::

    policy_kwargs: "dict(features_extractor_class=importlib.import_module('agents.features').ErrorLogFeatures,
                         features_extractor_kwargs=dict(scale=1e-3), ...)"

:func:`agents.mlp.ppo_layers` copies it into the NumPy forward pass as a ``"log_errors"``
layer (:func:`log_errors` is the one formula both use).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

from omr_gym.validation import boolean, positive_float, positive_int

__all__ = ["DEFAULT_COUNT", "DEFAULT_SCALE", "ErrorLogFeatures", "log_errors"]

#: The error scale in m (and rad) below which the log feature is linear.
DEFAULT_SCALE = 1e-3
#: The observation values transformed: x_e, y_e, theta_e.
DEFAULT_COUNT = 3


def log_errors(errors: Any, scale: Any, xp: Any, magnitude: bool = False) -> Any:
    """``sign(e) * log1p(|e| / scale)``, element-wise, for NumPy (``xp=np``) or torch (``xp=torch``).

    Args:
        errors: The errors e (m or rad), an array or tensor whose last axis matches ``scale``.
        scale: The scale(s) in the errors' units, positive.
        xp: The array module: ``numpy`` or ``torch``.
        magnitude: ``log1p(|e| / scale)`` without the sign.

    Returns:
        The features, dimensionless, same shape as ``errors``.
    """
    magnitudes = xp.log1p(xp.abs(errors) / scale)
    return magnitudes if magnitude else xp.sign(errors) * magnitudes


class ErrorLogFeatures(BaseFeaturesExtractor):
    """The observation followed by :func:`log_errors` of its first ``count`` values.

    Args:
        observation_space: The env's 1-D Box observation space.
        scale: The error scale in m / rad (default :data:`DEFAULT_SCALE`), positive.
        count: How many leading observation values get a log copy (default 3: x_e, y_e,
            theta_e), from 1 to the observation's size.
        gain: The factor on the features (default 1), positive.
        magnitude: Append the magnitudes ``log1p(|e| / scale)`` instead of the signed features.

    Raises:
        ValueError: A space that is not a 1-D Box, a bad ``scale`` or ``count``.
    """

    def __init__(
        self,
        observation_space: gym.spaces.Space,
        scale: float = DEFAULT_SCALE,
        count: int = DEFAULT_COUNT,
        gain: float = 1.0,
        magnitude: bool = False,
    ) -> None:
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
            raise ValueError(f"observation_space must be a 1-D Box, got {observation_space!r}")
        size = int(observation_space.shape[0])
        scale, gain = positive_float("scale", scale), positive_float("gain", gain)
        if positive_int("count", count) > size:
            raise ValueError(f"count must be at most the observation size {size}, got {count!r}")
        super().__init__(observation_space, features_dim=size + int(count))
        self.scale = scale
        self.count = int(count)
        self.gain = gain
        self.magnitude = boolean("magnitude", magnitude)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        """The features (B, n + count) of observations (B, n)."""
        flat = observations.flatten(1).float()
        features = log_errors(flat[:, : self.count], self.scale, torch, self.magnitude)
        return torch.cat([flat, self.gain * features], dim=1)
