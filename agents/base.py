"""The agents protocol: every agent chooses the forward velocity u_R in m/s."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Agent"]


@runtime_checkable
class Agent(Protocol):
    """``reset()`` at the start of an episode, then ``act(observation, info)`` each step.

    ``info`` is the dict the env returned with ``observation`` (from ``reset`` or the last
    ``step``); agents that need more than the observation read it from there.
    """

    def reset(self) -> None: ...

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float: ...
