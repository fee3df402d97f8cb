"""Training-time experts that may look at the simulated robot's true state (never agents).

:class:`DelayCompensated` wraps an expert (MPC15) for the demonstrations and DAgger rounds
of a perturbed env: under an actuation delay of d steps the u_R chosen now acts only after
the d commands in flight, so it labels each state with the expert's u_R **at the true state
the command will act from**: a copy of the env is stepped d times (the commands in flight
act; what the copy is sent is queued behind them and never acts within those d steps), and
the expert is asked at the copy's true pose, virtual vehicle and observation.  Without a
delay it asks at the current true pose.  It reads the plant through the env object
(``info["truth"]`` and a deep copy), which only the training harness may do: the policy
cloned from its labels sees the measured observation and the commands in flight only.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from omr_gym.controller import Controller
from omr_gym.info import TRUTH_KEY

__all__ = ["DelayCompensated", "delay_compensated"]


class DelayCompensated:
    """``expert`` asked at the true state its command will act from (module docstring).

    Args:
        expert: the expert (reads ``info["pose"]``, ``info["s"]``, ``info["max_feasible_speed"]``).
        env: the env the expert labels (wrapped or not).
    """

    def __init__(self, expert: Controller, env: gym.Env) -> None:
        self.expert = expert
        self.env = env

    def reset(self) -> None:
        """Reset the expert."""
        self.expert.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The expert's u_R at the true state after the commands in flight."""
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
