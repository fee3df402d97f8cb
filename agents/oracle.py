"""Agents handed the simulated robot's true state: the one module of ``agents/`` that reads ``info["truth"]``.

Every other agent acts on what a controller on the robot can know: the measured pose and
errors, what it commanded, its model of the rest (``tests/test_perturbation.py`` parses
``agents/*.py`` and fails if any other module reads the truth key).  The two here read it
on purpose, and neither is deployable:

- :class:`OracleAgent` (``MPC15-oracle`` in ``evaluate.py``) is the evaluation's upper
  bound: it wraps an :class:`agents.mpc_plant.PlantMPCAgent` and, at the first ``act()`` of
  an episode (the reset's ``info``), reads the true traction, wheel limit and wheel distance
  from ``info["truth"]``, the delay and motor time constant from
  ``env.unwrapped.config.plant``, and hands that model to the agent with ``set_plant``.
  The agent then sees the measured pose as the robot does (docs/mpc.md, "The plant-aware
  MPC").
- :class:`DelayCompensated` labels the demonstrations and DAgger rounds of a perturbed env
  for training: under an actuation delay of d steps the u_R chosen now acts only after the
  d commands in flight, so it asks the expert (MPC15) for its u_R **at the true state the
  command will act from**: a copy of the env is stepped d times (the commands in flight
  act; what the copy is sent is queued behind them and never acts within those d steps),
  and the expert is asked at the copy's true pose, virtual vehicle and observation.  Without
  a delay it asks at the current true pose.  The policy cloned from its labels sees the
  measured observation and the commands in flight only.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np

from omr_gym.controller import Controller
from omr_gym.info import TRUTH_KEY

if TYPE_CHECKING:
    from agents.mpc_plant import PlantModel, PlantMPCAgent  # CasADi: only the oracle's MPC needs it

__all__ = ["DelayCompensated", "OracleAgent", "delay_compensated", "true_plant"]


# --------------------------------------------------------------------------- the evaluation's upper bound


def true_plant(info: dict[str, Any], config: Any) -> PlantModel:
    """The episode's true plant from a reset's ``info`` and the env's config.

    Args:
        info: The env's ``info`` (its ``"truth"`` key: traction, q_max in m/s, wheel_distance in m).
        config: ``env.unwrapped.config`` (``plant.delay_steps``, ``plant.motor_time_constant`` in s).

    Returns:
        The plant model a :class:`agents.mpc_plant.PlantMPCAgent` predicts through.

    Raises:
        ValueError: ``info`` has no truth, or the truth lacks a field.
    """
    from agents.mpc_plant import PlantModel  # CasADi: only the oracle's MPC needs it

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
    """A :class:`agents.mpc_plant.PlantMPCAgent` given each episode's true plant at its first step.

    ``reset()``, ``act(observation, info)`` and ``stats()`` as for any agent; other
    attributes are the wrapped agent's.

    Args:
        agent: The plant-aware MPC to hand the plant to.
        env: The env it drives (its ``unwrapped.config.plant`` gives the delay and motor lag).

    Raises:
        ValueError: ``agent`` is not a :class:`agents.mpc_plant.PlantMPCAgent`.
    """

    def __init__(self, agent: PlantMPCAgent, env: Any) -> None:
        from agents.mpc_plant import PlantMPCAgent  # CasADi: only the oracle's MPC needs it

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


# --------------------------------------------------------------------------- training labels


class DelayCompensated:
    """``expert`` asked at the true state its command will act from (the module docstring).

    Args:
        expert: The expert (reads ``info["pose"]``, ``info["s"]``, ``info["max_feasible_speed"]``).
        env: The env the expert labels (wrapped or not).
    """

    def __init__(self, expert: Controller, env: gym.Env) -> None:
        self.expert = expert
        self.env = env

    def reset(self) -> None:
        """Reset the expert."""
        self.expert.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The expert's u_R in m/s at the true state after the commands in flight."""
        base: Any = self.env.unwrapped
        delay = int(base.config.plant.delay_steps)
        obs, ahead = observation, info
        if delay:
            sim = copy.deepcopy(base, memo={id(base.path): base.path})  # the path is shared: the MPC's model cache
            for _ in range(delay):
                obs, _, terminated, _, ahead = sim.step(np.array([0.0]))
                if terminated:  # off the path within the delay: no state to plan from
                    obs, ahead = observation, info
                    break
        true = {**ahead, "pose": np.asarray(ahead[TRUTH_KEY]["pose"], dtype=float)}
        if "path" in info:  # a reset: the expert learns the episode's path from it
            true["path"] = info["path"]
        return float(self.expert.act(obs, true))


@dataclass(frozen=True)
class _Wrapper:
    """A picklable ``(expert, env) -> DelayCompensated`` (the demonstration workers unpickle it)."""

    def __call__(self, expert: Controller, env: gym.Env) -> Controller:
        return DelayCompensated(expert, env)


#: The wrapper :func:`agents.bc.collect` takes as ``expert_wrapper``.
delay_compensated = _Wrapper()
