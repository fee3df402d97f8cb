"""Behaviour cloning of the MPC expert into an SB3 PPO policy, with optional DAgger rounds.

1. :func:`collect` rolls out episodes across processes and records (observation, expert
   u_R, reward).  Without a learner the expert drives (demonstrations); with a learner the
   learner drives and the expert only labels the states it visits (DAgger).
2. :func:`fit_policy` fits the ActorCriticPolicy's mean action to the expert's u_R with a
   plain MSE loss (and, optionally, its value head to discounted returns of the expert).

An episode is a :class:`Task`: a path spec (``"eight"``, ``"circle"``, ``"circle:R"`` for a
circle of radius R m, ``"random"``), a reset seed (the env's random start and, on
``"random"``, its curve) and a length in steps.  Experts: ``"mpc15"`` (``agents.mpc``,
horizon 15), ``"mpc3"``, and ``"feasible"`` (the closed-form baseline, for quick tests).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["Demonstrations", "Task", "collect", "fit_policy", "make_expert", "make_task_env"]


@dataclass(frozen=True)
class Task:
    """One episode: path spec, reset seed, length in steps."""

    path: str
    seed: int
    steps: int


@dataclass
class Demonstrations:
    """Samples (observation, expert u_R in m/s) with each sample's discounted return-to-go
    (``returns``, NaN where the episode ended too soon to estimate it) and the largest
    feasible u_R at its state (``limits``, ``info["max_feasible_speed"]``, m/s)."""

    observations: np.ndarray  # (M, n) float32
    actions: np.ndarray  # (M,) float64, the expert's u_R
    returns: np.ndarray  # (M,) float64
    episode_costs: np.ndarray  # (episodes,) sum of -reward of the driving agent
    limits: np.ndarray | None = None  # (M,) float64, largest feasible u_R (inf: none known)

    def limit_array(self) -> np.ndarray:
        """``limits``, or +inf everywhere when they were not recorded."""
        return np.full(len(self), np.inf) if self.limits is None else self.limits

    def __len__(self) -> int:
        return len(self.actions)

    @staticmethod
    def concatenate(parts: list[Demonstrations]) -> Demonstrations:
        return Demonstrations(
            np.concatenate([p.observations for p in parts]),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.returns for p in parts]),
            np.concatenate([p.episode_costs for p in parts]),
            np.concatenate([p.limit_array() for p in parts]),
        )


def make_path_spec(spec: str):
    """The env's ``path`` argument for a task path spec (``"circle:R"`` -> a Circle of radius R)."""
    if spec.startswith("circle:"):
        from omr_gym.paths import Circle

        return Circle(radius=float(spec.split(":", 1)[1]))
    return spec


def make_task_env(spec: str, observation: str, max_steps: int, **env_kwargs):
    import gymnasium as gym

    import omr_gym  # noqa: F401  (registers the env)

    return gym.make("OMRPathFollow-v0", path=make_path_spec(spec), observation=observation,
                    max_episode_steps=max_steps, **env_kwargs)


def make_expert(name: str, env, jit: bool = True):
    """The expert agent ``name`` for ``env``."""
    if name == "feasible":
        from agents.constant import FeasibleSpeedAgent

        return FeasibleSpeedAgent.from_env(env)
    if name in ("mpc15", "mpc3"):
        from agents.mpc import MPCAgent

        return MPCAgent.from_env(env, horizon=int(name[3:]), jit=jit)
    raise ValueError(f"unknown expert {name!r}; valid: 'mpc15', 'mpc3', 'feasible'")


_CACHE: dict[tuple, tuple[Any, Any]] = {}


def _worker_setup() -> None:
    # One BLAS / torch thread per worker: the workers themselves are the parallelism.
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def _rollout(args) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    task, expert_name, observation, env_kwargs, learner, guard, gamma, return_horizon = args
    from agents.policy import forward

    key = (task.path, expert_name, observation, tuple(sorted(env_kwargs.items())))
    if key not in _CACHE:
        env = make_task_env(task.path, observation, 10**9, **env_kwargs)
        # A random curve is new at every reset: compiling its model would cost more than
        # the episode, so its MPC runs in CasADi's virtual machine.
        _CACHE[key] = (env, make_expert(expert_name, env, jit=task.path != "random"))
    env, expert = _CACHE[key]
    obs, info = env.reset(seed=task.seed)
    expert.reset()
    observations, labels, rewards, limits = [], [], [], []
    for _ in range(task.steps):
        u_expert = float(expert.act(obs, info))
        observations.append(obs)
        labels.append(u_expert)
        limits.append(float(info["max_feasible_speed"]))
        u = u_expert
        if learner is not None:
            u = min(max(float(forward(learner, np.asarray(obs, dtype=float))[0]), 0.0),
                    env.unwrapped.config.u_max)
            if guard:
                u = min(u, float(info["max_feasible_speed"]))
        obs, reward, terminated, truncated, info = env.step(u)
        rewards.append(reward)
        if terminated or truncated:
            break
    r = np.asarray(rewards)
    returns = np.full(len(r), np.nan)
    acc = 0.0
    for k in range(len(r) - 1, -1, -1):
        acc = r[k] + gamma * acc
        returns[k] = acc
    if not terminated:  # cut-off episode: the tail's return-to-go is not known
        returns[max(len(r) - return_horizon, 0):] = np.nan
    return (np.asarray(observations, dtype=np.float32), np.asarray(labels), returns, float(-r.sum()),
            np.asarray(limits))


def collect(
    tasks: list[Task],
    expert: str = "mpc15",
    observation: str = "extended",
    workers: int = 2,
    learner=None,
    guard: bool = True,
    gamma: float = 0.99,
    return_horizon: int = 300,
    env_kwargs: dict | None = None,
) -> Demonstrations:
    """Roll out ``tasks`` in ``workers`` processes and return the expert-labelled samples.

    ``learner``: NumPy MLP layers (:func:`agents.policy.numpy_mlp`) that drive instead of the
    expert (DAgger), through the wheel-limit guard if ``guard``.
    """
    args = [(t, expert, observation, dict(env_kwargs or {}), learner, guard, gamma, return_horizon)
            for t in tasks]
    if workers <= 1:
        results = [_rollout(a) for a in args]
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_worker_setup) as pool:
            results = pool.map(_rollout, args, chunksize=max(1, len(args) // (4 * workers)))
    return Demonstrations(
        np.concatenate([r[0] for r in results]),
        np.concatenate([r[1] for r in results]),
        np.concatenate([r[2] for r in results]),
        np.array([r[3] for r in results]),
        np.concatenate([r[4] for r in results]),
    )


def fit_policy(
    policy,
    data: Demonstrations,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    value_weight: float = 0.5,
    seed: int = 0,
    log=None,
    label_margin: float = 0.0,
    limit_weight: float = 0.0,
) -> list[float]:
    """Fit ``policy``'s mean action to the expert's u_R by MSE (Adam); returns the action
    loss per epoch (m^2/s^2).  With ``value_weight`` > 0 the value head is fitted to the
    known discounted returns too, so that PPO starts with a critic for this policy.

    Wheel limit: the labels are ``min(u_expert, (1 - label_margin) * limit)`` with ``limit``
    the sample's largest feasible u_R (``data.limits``), so that the fit's error lands
    inside the limit rather than half of it over where the expert rides the limit; and
    ``limit_weight`` > 0 adds ``limit_weight * mean(max(0, mean_action - limit)^2)``, a
    one-sided penalty on predictions over the limit itself.
    """
    import torch

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    device = policy.device
    obs = torch.as_tensor(data.observations, dtype=torch.float32, device=device)
    if not 0.0 <= label_margin < 1.0:
        raise ValueError(f"label_margin must be in [0, 1), got {label_margin!r}")
    limits = data.limit_array()
    labels = np.minimum(data.actions, (1.0 - label_margin) * limits)
    act = torch.as_tensor(labels, dtype=torch.float32, device=device).reshape(-1, 1)
    lim = torch.as_tensor(np.minimum(limits, 1e6), dtype=torch.float32, device=device).reshape(-1, 1)
    ret = torch.as_tensor(np.nan_to_num(data.returns), dtype=torch.float32, device=device).reshape(-1, 1)
    has_ret = torch.as_tensor(np.isfinite(data.returns), device=device).reshape(-1, 1)
    params = [p for name, p in policy.named_parameters() if name != "log_std"]
    optimiser = torch.optim.Adam(params, lr=lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimiser, T_max=max(epochs, 1))
    losses: list[float] = []
    n = len(data)
    policy.train()
    for epoch in range(epochs):
        order = torch.as_tensor(rng.permutation(n), device=device)
        total = 0.0
        for start in range(0, n, batch_size):
            idx = order[start : start + batch_size]
            features = policy.extract_features(obs[idx])
            latent_pi, latent_vf = policy.mlp_extractor(features)
            mean = policy.action_net(latent_pi)
            loss = torch.mean((mean - act[idx]) ** 2)
            total += float(loss.detach()) * len(idx)
            if limit_weight > 0:
                loss = loss + limit_weight * torch.mean(torch.relu(mean - lim[idx]) ** 2)
            if value_weight > 0:
                mask = has_ret[idx]
                if bool(mask.any()):
                    value = policy.value_net(latent_vf)
                    loss = loss + value_weight * torch.mean(((value - ret[idx]) ** 2)[mask])
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        schedule.step()
        losses.append(total / n)
        if log is not None:
            log(epoch, losses[-1])
    policy.eval()
    return losses
