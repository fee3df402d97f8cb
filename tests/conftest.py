"""Shared fixtures and helpers: the env id, env factories and the drive helper.

The fast loop is ``python -m pytest -m "not slow"``; the README's test command runs
everything.
"""

from __future__ import annotations

import os
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import settings

import omr_gym

ENV_ID = omr_gym.ENV_ID

# CI runs the property tests on a fixed sequence of examples (Hypothesis's derandomize), so
# that a submission's CI result is the one its author saw with CI=true; a developer's runs
# keep exploring new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")
#: A small open waypoint path (m), for tests that need a WaypointPath.
WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6], [4.0, 0.0], [5.0, 0.5]])


def make_env(**kwargs: Any) -> gym.Env:
    """``gym.make(OMRPathFollow-v0, **kwargs)``."""
    return gym.make(ENV_ID, **kwargs)


def drive(env: gym.Env, agent: Any, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """``steps`` steps of ``agent`` from ``reset(seed)``; returns the actions, the last observation and info."""
    obs, info = env.reset(seed=seed)
    agent.reset()
    actions = []
    for _ in range(steps):
        u = agent.act(obs, info)
        actions.append(u)
        obs, _, terminated, truncated, info = env.step(np.array([u]))
        if terminated or truncated:
            break
    return np.array(actions), obs, info


@pytest.fixture
def env_factory():
    """A factory of envs closed at the end of the test."""
    made: list[gym.Env] = []

    def factory(**kwargs: Any) -> gym.Env:
        env = make_env(**kwargs)
        made.append(env)
        return env

    yield factory
    for env in made:
        env.close()
