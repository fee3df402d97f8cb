"""PPO's validation set: random starts on the training path mixture, never an evaluation start.

:func:`validation_cost` drives a policy's raw network (no guard, clip saturation, the
evaluation env's ``wheel_penalty`` 0) for ``steps`` steps from ``episodes`` starts in one
batched env and returns the mean episode cost and the saturated steps; under domain
randomisation the starts are spread round-robin over the perturbation scales (one batched
env per scale) and the policy acts behind its wheel-limit guard, as it ships.  The starts are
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
from harness.suites import VALIDATION_SEED
from harness.train_options import TrainOptions, path_counts
from omr_gym.history import HistoryBuffer, design_values
from omr_gym.vector_env import OMRPathFollowVectorEnv

__all__ = ["VALIDATION_SEED", "validation_cost"]


def _far_indices(episodes: int, far_share: float) -> np.ndarray:
    if far_share <= 0.0:
        return np.zeros(0, dtype=int)
    every = max(1, round(1.0 / far_share))
    return np.arange(0, episodes, every)


def validation_cost(
    policy: Any, options: TrainOptions, episodes: int, far_share: float, steps: int = 1200
) -> dict[str, Any]:
    """Mean episode cost and saturated steps of ``policy`` on the validation starts.

    The raw network (no guard) on the paper's robot.  Under domain randomisation
    (``options.randomised``) start k runs at ``options.scale_of(k)`` (one batched env per
    scale, as PPO's training env), and the policy acts as it ships: behind the wheel-limit
    guard ``min(u_R, info["max_feasible_speed"])`` when ``options.guard``.  With the history
    observation the envs observe the extended values, the last D commands sent, the past
    errors and the design constants the options ask for
    (:class:`omr_gym.history.HistoryBuffer`, as :class:`harness.dr_env.VecCommandHistory`).

    Args:
        policy: an SB3 ``ActorCriticPolicy`` (``model.policy``) with the options' observation.
        options: the run's options (path mixture, observation, perturbation and its scales, guard).
        episodes: validation starts.
        far_share: share of far starts.
        steps: steps per episode.

    Returns:
        ``cost`` (mean episode cost), ``saturated`` (steps over all episodes; the nominal
        limit's, ``info["saturated"]``), ``episodes``; under domain randomisation also
        ``cost_by_scale`` (the mean episode cost at each scale, in the scales' first order).
    """
    specs = path_counts(options.paths, episodes)
    groups = options.scale_groups(episodes) if options.randomised else {1.0: list(range(episodes))}
    far = set(_far_indices(episodes, far_share).tolist())
    rng = np.random.default_rng(VALIDATION_SEED)
    layers = numpy_mlp(policy)
    cost = np.zeros(episodes)
    saturated = 0
    for scale, idx in groups.items():
        venv = OMRPathFollowVectorEnv(
            num_envs=len(idx),
            paths=[make_path_spec(specs[k]) for k in idx],
            observation="extended" if options.observed_history() else options.observation.value,
            saturation="clip",
            max_episode_steps=steps,
            **options.env_kwargs(scale),
        )
        obs, limit = _starts(venv, idx, far, rng)
        cost[idx], steps_over = _drive(venv, layers, options, obs, limit, steps)
        saturated += steps_over
    out: dict[str, Any] = {"cost": float(cost.mean()), "saturated": saturated, "episodes": episodes}
    if options.randomised:
        out["cost_by_scale"] = [float(cost[idx].mean()) for idx in groups.values()]
    return out


def _starts(venv: OMRPathFollowVectorEnv, idx: list[int], far: set[int], rng: np.random.Generator) -> tuple[Any, Any]:
    """Reset start k of ``idx`` from seed ``VALIDATION_SEED + k``, the ``far`` ones moved further out.

    Returns:
        The observations and the largest feasible u_R of every sub-env (m/s).
    """
    obs, info = venv.reset(seed=[VALIDATION_SEED + k for k in idx])
    limit = np.array(info["max_feasible_speed"], dtype=float)
    for local, k in enumerate(idx):
        if k not in far:
            continue
        x, y, theta = (float(v) for v in info["pose"][local])
        distance, direction = rng.uniform(0.5, 1.0), rng.uniform(-math.pi, math.pi)
        pose = (
            x + distance * math.cos(direction),
            y + distance * math.sin(direction),
            theta + rng.uniform(-1, 1) * math.pi / 4,
        )
        mask = np.zeros(len(idx), dtype=bool)
        mask[local] = True
        obs, moved = venv.reset(options={"reset_mask": mask, "pose": pose, "s": float(info["s"][local])})
        limit[local] = float(moved["max_feasible_speed"][local])
    return obs, limit


def _drive(
    venv: OMRPathFollowVectorEnv, layers: Any, options: TrainOptions, obs: Any, limit: Any, steps: int
) -> tuple[np.ndarray, int]:
    """Every sub-env's episode cost (each counted until it ends) and the saturated steps."""
    history = options.observed_history()
    guard = options.guard and options.randomised
    buffer = None
    if history:
        design = np.tile(design_values(venv.config), (venv.num_envs, 1)) if options.design_context else None
        buffer = HistoryBuffer(venv.num_envs, history, venv.config.u_max, design, options.error_history)
        obs = buffer.start(obs)
    cost = np.zeros(venv.num_envs)
    saturated = 0
    running = np.ones(venv.num_envs, dtype=bool)
    for _ in range(steps):
        u = np.clip(forward(layers, obs.astype(np.float64))[:, 0], 0.0, venv.config.u_max)
        if guard:
            u = np.minimum(u, limit)
        obs, reward, terminated, truncated, info = venv.step(u)
        if buffer is not None:
            buffer.send(u)
            obs = buffer.observe(obs)
        limit = np.asarray(info["max_feasible_speed"], dtype=float)
        cost[running] -= reward[running]
        saturated += int(np.sum(np.asarray(info["saturated"], dtype=bool) & running))
        running &= ~(terminated | truncated)
        if not running.any():
            break
    return cost, saturated
