"""Constant-speed and largest-feasible-speed baselines."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["ConstantSpeedAgent", "FeasibleSpeedAgent"]


class ConstantSpeedAgent:
    """Always commands u_R = ``speed`` m/s (the paper's NC/VC/VS/TP rows use u_ref = 0.2).

    Under each of the env's saturation strategies it gives the paper's columns: ``none``
    (NC), ``clip`` (VC), ``scale`` (VS), ``priority`` with share 0.25 / 0.5 (TP25 / TP50).
    """

    def __init__(self, speed: float = 0.2) -> None:
        if not (math.isfinite(speed) and speed >= 0):
            raise ValueError(f"speed must be a non-negative finite number in m/s, got {speed!r}")
        self.speed = float(speed)

    @classmethod
    def from_env(cls, env) -> ConstantSpeedAgent:
        return cls(env.unwrapped.config.u_ref)

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        return self.speed


class FeasibleSpeedAgent:
    """FS: u_R = min(u_ref, largest feasible u_R at the current state) (``info``'s
    ``max_feasible_speed``, closed form).  Never saturates at the sampling instant; a
    greedy one-step baseline that the paper does not have."""

    def __init__(self, u_ref: float = 0.2) -> None:
        if not (math.isfinite(u_ref) and u_ref > 0):
            raise ValueError(f"u_ref must be a positive finite number in m/s, got {u_ref!r}")
        self.u_ref = float(u_ref)

    @classmethod
    def from_env(cls, env) -> FeasibleSpeedAgent:
        return cls(env.unwrapped.config.u_ref)

    def reset(self) -> None:
        pass

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        return min(self.u_ref, float(info["max_feasible_speed"]))
