"""The oracle: a plant-aware MPC handed the episode's true plant (an upper bound, not deployable).

Agents never read ``info["truth"]`` (tests/test_perturbation.py enforces it); the evaluation
harness may.  :class:`OracleAgent` wraps an :class:`agents.mpc_plant.PlantMPCAgent`: at the
first ``act()`` of an episode (the reset's ``info``) it reads the true traction, wheel limit
and wheel distance from ``info["truth"]``, the delay and motor time constant from
``env.unwrapped.config.plant``, and hands that model to the agent with ``set_plant``.  The
agent then sees the measured pose as the robot does (docs/mpc.md, "The plant-aware MPC").
"""

from __future__ import annotations

from typing import Any

import numpy as np

from agents.mpc_plant import PlantModel, PlantMPCAgent
from omr_gym.info import TRUTH_KEY

__all__ = ["OracleAgent", "true_plant"]


def true_plant(info: dict[str, Any], config: Any) -> PlantModel:
    """The episode's true plant from a reset's ``info`` and the env's config.

    Args:
        info: the env's ``info`` (its ``"truth"`` key: traction, q_max, wheel_distance).
        config: ``env.unwrapped.config`` (``plant.delay_steps``, ``plant.motor_time_constant``).

    Raises:
        ValueError: ``info`` has no truth, or the truth lacks a field.
    """
    truth = info.get(TRUTH_KEY) if isinstance(info, dict) else None
    if truth is None:
        raise ValueError(f"the oracle needs info[{TRUTH_KEY!r}] (the env's true plant), which is missing")
    try:
        traction = tuple(float(c) for c in np.asarray(truth["traction"], dtype=float).ravel())
        q_max, wheel_distance = float(truth["q_max"]), float(truth["wheel_distance"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"info[{TRUTH_KEY!r}] lacks the plant's traction, q_max or wheel_distance: {exc}") from None
    plant = config.plant
    return PlantModel(
        delay_steps=plant.delay_steps,
        motor_time_constant=plant.motor_time_constant,
        traction=traction,  # type: ignore[arg-type]
        q_max=q_max,
        wheel_distance=wheel_distance,
    )


class OracleAgent:
    """A :class:`PlantMPCAgent` given each episode's true plant at its first step.

    ``reset()``, ``act(observation, info)`` and ``stats()`` as for any agent; other
    attributes are the wrapped agent's.
    """

    def __init__(self, agent: PlantMPCAgent, env: Any) -> None:
        if not isinstance(agent, PlantMPCAgent):
            raise ValueError(f"OracleAgent wraps a PlantMPCAgent, got {type(agent).__name__}")
        self.agent = agent
        self._config = env.unwrapped.config
        self._fresh = True

    def reset(self) -> None:
        """Start an episode: the next ``act()`` reads the new plant."""
        self.agent.reset()
        self._fresh = True

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """u_R in m/s; at an episode's first step the true plant is handed to the agent first."""
        if self._fresh:
            self.agent.set_plant(true_plant(info, self._config))
            self._fresh = False
        return self.agent.act(observation, info)

    def stats(self) -> dict[str, float]:
        """The wrapped MPC's statistics (solve times, iterations, failures, steps)."""
        return self.agent.stats()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.agent, name)
