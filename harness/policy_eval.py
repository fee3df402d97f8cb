"""A trained policy against MPC15.

The paper scenario (during and after training) and random starts on several paths
(generalisation).  Every episode runs through :func:`omr_gym.rollout.rollout`.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from omr_gym import ENV_ID, EPISODE_STEPS
from omr_gym.controller import Controller
from omr_gym.rollout import Episode, rollout

__all__ = ["episode_summary", "evaluate_policy_vs_mpc", "mpc_reference", "paper_episode", "paper_line"]


def episode_summary(episode: Episode) -> dict[str, Any]:
    """``cost``, ``travel`` (m), ``saturated`` (steps), ``steps`` and ``terminated`` of an episode."""
    return {
        "cost": episode.cost,
        "travel": episode.travel,
        "saturated": episode.metrics.saturated_steps,
        "steps": episode.steps,
        "terminated": episode.terminated,
    }


def paper_episode(agent: Controller, observation: str, steps: int = EPISODE_STEPS) -> dict[str, Any]:
    """One episode from the paper's start (clip saturation): :func:`episode_summary`.

    A policy that names its env (``agent.env_observation``, ``agent.wrap_env``: an
    ``"extended+history"`` policy) gets it.
    """
    env = gym.make(
        ENV_ID, observation=getattr(agent, "env_observation", observation), saturation="clip", max_episode_steps=steps
    )
    wrap = getattr(agent, "wrap_env", None)
    if wrap is not None:
        env = wrap(env)
    return episode_summary(rollout(env, agent, options={"scenario": "paper"}))


def mpc_reference(observation: str, horizon: int = 15) -> dict[str, Any]:
    """MPC``horizon`` on the paper scenario (:func:`paper_episode`)."""
    from agents.mpc import MPCAgent

    env = gym.make(ENV_ID, observation=observation)
    return paper_episode(MPCAgent.from_env(env, horizon=horizon), observation)


def paper_line(result: dict[str, Any], reference: dict[str, Any] | None) -> str:
    """A paper-scenario result as one line (with its ratio to ``reference``'s cost if given)."""
    ratio = f", {result['cost'] / reference['cost']:.4f} x MPC15" if reference else ""
    return f"cost {result['cost']:.4f}{ratio}, travel {result['travel']:.4f} m, {result['saturated']} saturated steps"


def _summarise(episodes: Sequence[dict[str, Any]], who: str) -> dict[str, float]:
    steps = sum(e["steps"] for e in episodes)
    return {
        f"{who}_cost": float(np.mean([e["cost"] for e in episodes])),
        f"{who}_travel": float(np.mean([e["travel"] for e in episodes])),
        f"{who}_saturated_fraction": sum(e["saturated"] for e in episodes) / steps,
        f"{who}_terminated": sum(e["terminated"] for e in episodes),
    }


def evaluate_policy_vs_mpc(
    agent: Controller,
    paths: Iterable[str] = ("eight", "circle", "random"),
    seeds: Iterable[int] = range(20),
    horizon: int = 15,
    observation: str = "extended",
    unguarded: bool = True,
) -> dict[str, dict[str, float]]:
    """Generalisation: ``agent`` and MPC``horizon`` over ``reset(seed=i)`` starts on each path.

    Args:
        agent: the policy (a :class:`agents.policy.PolicyAgent`, or any agent).
        paths: path names; each gets 1200-step episodes with clip saturation.
        seeds: the reset seeds (never used in training, which draws from 100000 up).
        horizon: the MPC's horizon.
        observation: the env's observation variant (the policy's).
        unguarded: with an agent that acts through the wheel-limit guard (``agent.guard``),
            evaluate the raw network on the same starts too (keys ``unguarded_*``).

    Returns:
        Per path: mean cost, travel, saturated fraction and terminations of each agent
        (``policy_*``, ``mpc_*``, ``unguarded_*``) and ``cost_ratio`` (policy / MPC).
    """
    from agents.mpc import MPCAgent

    agents: dict[str, Controller] = {"policy": agent}
    if unguarded and getattr(agent, "guard", False):
        raw = copy.copy(agent)
        raw.guard = False  # type: ignore[attr-defined]
        agents["unguarded"] = raw
    seeds = list(seeds)
    results: dict[str, dict[str, float]] = {}
    for path in paths:
        env = gym.make(ENV_ID, path=path, observation=observation)
        agents["mpc"] = MPCAgent.from_env(env, horizon=horizon, jit=path != "random")
        rows: dict[str, list[dict[str, Any]]] = {who: [] for who in agents}
        for seed in seeds:
            for who, a in agents.items():
                rows[who].append(episode_summary(rollout(env, a, seed=seed)))
        summary: dict[str, float] = {}
        for who, episodes in rows.items():
            summary.update(_summarise(episodes, who))
        summary["cost_ratio"] = summary["policy_cost"] / summary["mpc_cost"]
        if "unguarded" in agents:
            summary["unguarded_cost_ratio"] = summary["unguarded_cost"] / summary["mpc_cost"]
        results[path] = summary
    return results
