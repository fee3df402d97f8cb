"""PPO's validation set: random starts on the training path mixture, never an evaluation start.

:func:`validation_cost` drives a policy's raw network (no guard, clip saturation, the
evaluation env's ``wheel_penalty`` 0) for ``steps`` steps from ``episodes`` starts in one
batched env and returns the mean episode cost and the saturated steps.  The starts are
seeded ``VALIDATION_SEED + k`` (400000 up: above the evaluation seeds 0..19, the
demonstrations' 100000 up, DAgger's 200000 up and PPO's 300000 up); sub-env k runs on
path ``path_counts(paths, episodes)[k]``.  A share ``far_share`` of them (every
``round(1 / far_share)``-th) starts far from the path: the random start's pose moved by a
further 0.5-1.0 m in a random direction and turned by up to pi/4, drawn from its own
generator, so that the set also holds starts with a long transient at the wheel limit,
like the paper's, without being the paper's start.

:class:`harness.callbacks.SelectOnValidation` scores the cloned policy and every
``eval_freq`` PPO steps on it, and the run ends with the best-scoring weights.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from agents.bc import make_path_spec
from agents.mlp import forward, numpy_mlp
from harness.train_options import TrainOptions, path_counts
from omr_gym.vector_env import OMRPathFollowVectorEnv

__all__ = ["VALIDATION_SEED", "validation_cost"]

VALIDATION_SEED = 400_000


def _far_indices(episodes: int, far_share: float) -> np.ndarray:
    if far_share <= 0.0:
        return np.zeros(0, dtype=int)
    every = max(1, round(1.0 / far_share))
    return np.arange(0, episodes, every)


def validation_cost(
    policy: Any, options: TrainOptions, episodes: int, far_share: float, steps: int = 1200
) -> dict[str, Any]:
    """Mean episode cost and saturated steps of ``policy``'s raw network on the validation starts.

    Args:
        policy: an SB3 ``ActorCriticPolicy`` (``model.policy``) with the options' observation.
        options: the run's options (path mixture, observation, perturbation of scale 1).
        episodes: validation starts.
        far_share: share of far starts.
        steps: steps per episode.

    Returns:
        ``cost`` (mean episode cost), ``saturated`` (steps over all episodes), ``episodes``.
    """
    specs = path_counts(options.paths, episodes)
    observation = "extended" if options.observation.value == "extended+history" else options.observation.value
    venv = OMRPathFollowVectorEnv(
        num_envs=episodes,
        paths=[make_path_spec(s) for s in specs],
        observation=observation,
        saturation="clip",
        max_episode_steps=steps,
    )
    obs, info = venv.reset(seed=[VALIDATION_SEED + k for k in range(episodes)])
    rng = np.random.default_rng(VALIDATION_SEED)
    for k in _far_indices(episodes, far_share):
        x, y, theta = (float(v) for v in info["pose"][k])
        distance, direction = rng.uniform(0.5, 1.0), rng.uniform(-math.pi, math.pi)
        pose = (
            x + distance * math.cos(direction),
            y + distance * math.sin(direction),
            theta + rng.uniform(-1, 1) * math.pi / 4,
        )
        mask = np.zeros(episodes, dtype=bool)
        mask[k] = True
        obs, _ = venv.reset(options={"reset_mask": mask, "pose": pose, "s": float(info["s"][k])})
    layers = numpy_mlp(policy)
    cost = np.zeros(episodes)
    saturated = 0
    running = np.ones(episodes, dtype=bool)
    for _ in range(steps):
        u = np.clip(forward(layers, obs.astype(np.float64))[:, 0], 0.0, venv.config.u_max)
        obs, reward, terminated, truncated, info = venv.step(u)
        cost[running] -= reward[running]
        saturated += int(np.sum(np.asarray(info["saturated"], dtype=bool) & running))
        running &= ~(terminated | truncated)
        if not running.any():
            break
    return {"cost": float(cost.mean()), "saturated": saturated, "episodes": episodes}
