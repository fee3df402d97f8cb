"""Behaviour cloning of the MPC expert into an SB3 PPO policy, with optional DAgger rounds.

1. :func:`collect` rolls out episodes across processes with :func:`omr_gym.rollout.rollout`
   (the project's one rollout loop) and records (observation, expert u_R, largest feasible
   u_R, reward) through a :class:`LabellingAgent` and a :class:`RewardLog` wrapper.  Without
   a learner the expert drives (demonstrations); with a learner the learner drives, through
   the wheel-limit guard (:class:`omr_gym.guard.GuardedAgent`), and the expert only labels
   the states it visits (DAgger).
2. :func:`fit_policy` fits the ActorCriticPolicy's mean action to the expert's u_R with a
   plain MSE loss (and, optionally, its value head to discounted returns of the expert).

An episode is a :class:`Task`: a path spec (``"eight"``, ``"circle"``, ``"circle:R"`` for a
circle of radius R m, ``"random"``), a reset seed (the env's random start and, on
``"random"``, its curve), a length in steps and optionally the episode's own env arguments
(a perturbation and its scale, for domain randomisation).  ``history=D`` builds every env
with ``observation="extended"`` behind :class:`omr_gym.history.CommandHistory` (the
``"extended+history"`` policies of :mod:`agents.policy`).  Experts (:class:`Expert`): ``"mpc15"``
(``agents.mpc``, horizon 15), ``"mpc3"``, and ``"feasible"`` (the closed-form baseline, for
quick tests).
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np

from agents.constant import FeasibleSpeedAgent
from agents.mlp import Layer, forward
from omr_gym import ENV_ID
from omr_gym.choices import Choice
from omr_gym.closed_loop import make_env_path
from omr_gym.controller import Controller
from omr_gym.guard import GuardedAgent
from omr_gym.history import CommandHistory
from omr_gym.path_spec import PathKind, parse_path_spec
from omr_gym.rollout import rollout

__all__ = [
    "Demonstrations",
    "Expert",
    "LabellingAgent",
    "MLPAgent",
    "RewardLog",
    "Task",
    "collect",
    "fit_policy",
    "make_expert",
    "make_path_spec",
    "make_task_env",
    "worker_pool",
]

if TYPE_CHECKING:
    import torch  # torch: only the fit needs it, not the demonstration workers
    from stable_baselines3.common.policies import (
        ActorCriticPolicy,  # torch: only the fit needs it, not the demonstration workers
    )


@dataclass(frozen=True)
class Task:
    """One episode: path spec, reset seed, length in steps, the episode's own env arguments."""

    path: str
    seed: int
    steps: int
    env_kwargs: tuple[tuple[str, Any], ...] = ()


@dataclass
class Demonstrations:
    """Expert-labelled samples.

    Samples (observation, expert u_R in m/s) with each sample's discounted return-to-go
    (``returns``, NaN where the episode ended too soon to estimate it) and the largest
    feasible u_R at its state (``limits``, ``info["max_feasible_speed"]``, m/s).
    """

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
        """The samples of ``parts``, in order (missing limits become +inf)."""
        return Demonstrations(
            np.concatenate([p.observations for p in parts]),
            np.concatenate([p.actions for p in parts]),
            np.concatenate([p.returns for p in parts]),
            np.concatenate([p.episode_costs for p in parts]),
            np.concatenate([p.limit_array() for p in parts]),
        )


class Expert(Choice):
    """The expert that labels the samples: MPC with horizon 15 or 3, the oracle MPC, or the closed-form baseline.

    ``ORACLE`` is MPC15-oracle (:class:`agents.oracle.OracleAgent`): MPC15 predicting through
    each episode's true plant (delay, motor lag, traction, battery limit, geometry), read from
    ``info["truth"]`` at the episode's first step.  A teacher for training only: the policy
    cloned from its labels sees the measured observation, never the truth.
    """

    MPC15 = "mpc15"
    MPC3 = "mpc3"
    ORACLE = "oracle"
    FEASIBLE = "feasible"  # the largest feasible u_R (agents.constant), for quick tests


def make_path_spec(spec: str) -> str:
    """The env's ``path`` argument for a task path spec: the spec itself, checked.

    A task's path is a name or a sized spec (``"circle:R"``) of the env's grammar
    (:func:`omr_gym.path_spec.parse_path_spec`), which the env takes as it is; equal specs
    share one path object in the batched env.

    Args:
        spec: The task path spec.

    Returns:
        ``spec``.

    Raises:
        ValueError: A spec the grammar refuses, or one that is not a name or a sized spec.
    """
    kind = parse_path_spec(spec).kind if isinstance(spec, str) else None
    if kind not in (PathKind.NAMED, PathKind.SIZED):
        raise ValueError(f"a task path is a path name or 'circle:<radius m>' / 'line:<length m>', got {spec!r}")
    return spec


def make_task_env(spec: str, observation: str, max_steps: int, **env_kwargs: Any) -> gym.Env:
    """An ``OMRPathFollow-v0`` env on the task path ``spec`` with ``max_steps`` steps per episode."""
    return gym.make(
        ENV_ID, path=make_path_spec(spec), observation=observation, max_episode_steps=max_steps, **env_kwargs
    )


def make_expert(name: str | Expert, env: gym.Env, jit: bool = True) -> Controller:
    """The expert agent ``name`` (an :class:`Expert`) for ``env``; ``jit`` compiles the MPC's model."""
    expert = Expert.parse(name)
    if expert is Expert.FEASIBLE:
        return FeasibleSpeedAgent.from_env(env)
    if expert is Expert.ORACLE:
        from agents.mpc_plant import PlantMPCAgent  # CasADi: only an MPC expert needs it
        from agents.oracle import OracleAgent

        return OracleAgent(PlantMPCAgent.from_env(env, horizon=15, jit=jit), env)
    from agents.mpc import MPCAgent  # CasADi: only an MPC expert needs it

    return MPCAgent.from_env(env, horizon=int(expert.value[3:]), jit=jit)


class MLPAgent:
    """The learner that drives in DAgger: the deterministic mean action of a NumPy MLP.

    The layers are :func:`agents.mlp.numpy_mlp`'s; u_R is clipped to [0, u_max], with no
    guard (wrap the agent in an :class:`omr_gym.guard.GuardedAgent` for it).
    """

    def __init__(self, layers: list[Layer], u_max: float) -> None:
        self.layers = layers
        self.u_max = float(u_max)

    def reset(self) -> None:
        """Nothing to reset: the network has no state."""

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The network's u_R in m/s for ``observation``, clipped to [0, u_max]."""
        u = float(forward(self.layers, np.asarray(observation, dtype=float))[0])
        return min(max(u, 0.0), self.u_max)


class LabellingAgent:
    """An agent that drives with ``driver`` and records the expert's labels.

    At every step it records the observation, the expert's u_R for it and
    ``info["max_feasible_speed"]``, and applies the driver's u_R (the expert's own when
    ``driver`` is None); an expert that keeps its own queue of commands in flight (the
    oracle's :meth:`agents.mpc_plant.PlantMPCAgent.record_sent`) is told the command sent.
    The expert is asked at every state, also when the learner drives (DAgger), so that its
    warm start follows the visited trajectory.
    """

    def __init__(self, expert: Controller, driver: Controller | None = None) -> None:
        self.expert = expert
        self.driver = driver
        self.observations: list[np.ndarray] = []
        self.labels: list[float] = []
        self.limits: list[float] = []

    def reset(self) -> None:
        """Reset the expert and the driver and forget the samples of the last episode."""
        self.expert.reset()
        if self.driver is not None:
            self.driver.reset()
        self.observations, self.labels, self.limits = [], [], []

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """Label ``observation`` with the expert's u_R; the driver's u_R (m/s) is applied."""
        label = float(self.expert.act(observation, info))
        self.observations.append(observation)
        self.labels.append(label)
        self.limits.append(float(info["max_feasible_speed"]))
        if self.driver is None:
            return label
        u = float(self.driver.act(observation, info))
        record_sent = getattr(self.expert, "record_sent", None)  # an expert that tracks its commands in flight
        if record_sent is not None:
            record_sent(u)
        return u


class RewardLog(gym.Wrapper):
    """Keeps the rewards of the current episode (``rewards``, cleared at reset)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.rewards: list[float] = []

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the log."""
        self.rewards = []
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and log the reward."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.rewards.append(float(reward))
        return obs, reward, terminated, truncated, info


@dataclass(frozen=True)
class _Job:
    """One :func:`_rollout` call (picklable for the worker processes)."""

    task: Task
    expert: Expert
    observation: str
    env_kwargs: dict[str, Any]
    learner: list[Layer] | None
    guard: bool
    gamma: float
    return_horizon: int
    history: int = 0
    expert_wrapper: Callable[[Controller, gym.Env], Controller] | None = None
    action_noise: float = 0.0
    design: bool = False
    error_history: int = 0


class NoisyExpert:
    """The driver of a demonstration with action noise: the labeller's label plus N(0, sigma^2).

    What the expert would do is still the label; the robot is driven off the expert's own
    path a little (DART), so that the commands sent, which an ``"extended+history"``
    policy observes, are not the labels themselves.
    """

    def __init__(self, labeller: LabellingAgent, sigma: float, seed: int, u_max: float) -> None:
        self.labeller, self.sigma, self.u_max = labeller, float(sigma), float(u_max)
        self.rng = np.random.default_rng(seed)

    def reset(self) -> None:
        """Nothing to reset (the generator runs on over the episode)."""

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The last label plus noise, clipped to [0, u_max]."""
        u = self.labeller.labels[-1] + self.sigma * float(self.rng.standard_normal())
        return min(max(u, 0.0), self.u_max)


_CACHE: dict[tuple[Any, ...], tuple[RewardLog, Controller]] = {}
#: Per worker: one Path object per task path spec, and one expert per path spec, expert and
#: observation, shared by the envs of every perturbation (the MPC plans with the nominal
#: model; its compiled model is cached per Path object, so compiling it once per path is enough).
_PATHS: dict[str, Any] = {}
_EXPERTS: dict[tuple[Any, ...], Controller] = {}


def _worker_setup(initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()) -> None:
    # One BLAS / torch thread per worker: the workers themselves are the parallelism.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if initializer is not None:
        initializer(*initargs)


def _task_env(job: _Job) -> tuple[RewardLog, Controller]:
    """The worker's env and expert for the job's path (built once per path, expert and env)."""
    kwargs = {**job.env_kwargs, **dict(job.task.env_kwargs)}
    key = (
        job.task.path,
        job.expert,
        job.observation,
        tuple(sorted(kwargs.items())),
        job.history,
        job.design,
        job.error_history,
    )
    if key not in _CACHE:
        observation = "extended" if job.history else job.observation
        spec = job.task.path
        if spec not in _PATHS:  # "random" stays a spec: a new curve at every reset
            _PATHS[spec] = spec if spec == "random" else make_env_path(make_path_spec(spec), None, 0)
        path: Any = _PATHS[spec]
        base = gym.make(ENV_ID, path=path, observation=observation, max_episode_steps=10**9, **kwargs)
        env = RewardLog(CommandHistory(base, job.history, job.design, job.error_history) if job.history else base)
        # The oracle reads its env's plant (delay, motor lag): one per perturbation, not shared.
        plant_key = tuple(sorted(kwargs.items())) if job.expert is Expert.ORACLE else ()
        expert_key = (spec, job.expert, job.observation, job.history, tuple(sorted(job.env_kwargs.items())), plant_key)
        if expert_key not in _EXPERTS:
            # A random curve is new at every reset: compiling its model would cost more than
            # the episode, so its MPC runs in CasADi's virtual machine.
            _EXPERTS[expert_key] = make_expert(job.expert, env, jit=spec != "random")
        expert = _EXPERTS[expert_key]
        _CACHE[key] = (env, expert if job.expert_wrapper is None else job.expert_wrapper(expert, env))
    return _CACHE[key]


def _returns_to_go(rewards: np.ndarray, gamma: float, terminated: bool, horizon: int) -> np.ndarray:
    """Discounted returns-to-go; NaN over the last ``horizon`` steps of a cut-off episode."""
    returns = np.full(len(rewards), np.nan)
    acc = 0.0
    for k in range(len(rewards) - 1, -1, -1):
        acc = rewards[k] + gamma * acc
        returns[k] = acc
    if not terminated:  # cut-off episode: the tail's return-to-go is not known
        returns[max(len(rewards) - horizon, 0) :] = np.nan
    return returns


def _rollout(job: _Job) -> Demonstrations:
    """One task: the expert (or the learner, through the guard if asked) drives, the expert labels."""
    env, expert = _task_env(job)
    driver: Controller | None = None
    if job.learner is not None:
        learner = MLPAgent(job.learner, env.unwrapped.config.u_max)  # type: ignore[attr-defined]
        # The exact closed-form limit (margin 0): the rollout passes float64 actions, and the
        # shipped models' DAgger rounds were collected with it.
        driver = GuardedAgent(learner, margin=0.0) if job.guard else learner
    labeller = LabellingAgent(expert, driver)
    if driver is None and job.action_noise > 0:
        u_max = env.unwrapped.config.u_max  # type: ignore[attr-defined]
        labeller.driver = NoisyExpert(labeller, job.action_noise, job.task.seed, u_max)
    episode = rollout(env, labeller, seed=job.task.seed, max_steps=job.task.steps)
    rewards = np.asarray(env.rewards)
    return Demonstrations(
        np.asarray(labeller.observations, dtype=np.float32),
        np.asarray(labeller.labels),
        _returns_to_go(rewards, job.gamma, episode.terminated, job.return_horizon),
        np.array([float(-rewards.sum())]),
        np.asarray(labeller.limits),
    )


@contextlib.contextmanager
def worker_pool(
    workers: int, initializer: Callable[..., None] | None = None, initargs: tuple[Any, ...] = ()
) -> Iterator[Any]:
    """Worker processes for several :func:`collect` calls (None for ``workers`` <= 1).

    The workers keep their envs and experts (the MPC's compiled model, a few seconds of C
    compilation per path and process) from one call to the next, so the demonstrations and
    the DAgger rounds of a run compile each path's model once per process, not once per call.
    The processes are ended (SIGTERM) when the block ends, also on an exception.

    Args:
        workers: processes.
        initializer: a picklable function each worker runs first, with ``initargs``
            (the training harness's signal handling and parent watch,
            :func:`harness.signals.worker_init`); None: none.
        initargs: its arguments.
    """
    if workers <= 1:
        yield None
        return
    with mp.get_context("spawn").Pool(workers, initializer=_worker_setup, initargs=(initializer, initargs)) as pool:
        yield pool


def collect(
    tasks: list[Task],
    expert: str | Expert = Expert.MPC15,
    observation: str = "extended",
    workers: int = 2,
    learner: list[Layer] | None = None,
    guard: bool = True,
    gamma: float = 0.99,
    return_horizon: int = 300,
    env_kwargs: dict[str, Any] | None = None,
    pool: Any = None,
    history: int = 0,
    expert_wrapper: Callable[[Controller, gym.Env], Controller] | None = None,
    action_noise: float = 0.0,
    design: bool = False,
    error_history: int = 0,
) -> Demonstrations:
    """Roll out ``tasks`` in ``workers`` processes and return the expert-labelled samples.

    Args:
        tasks: the episodes.
        expert: the labelling expert (an :class:`Expert` or its name).
        observation: the env's observation variant.
        workers: processes (1: in this process).
        learner: NumPy MLP layers (:func:`agents.mlp.numpy_mlp`) that drive instead of the
            expert (DAgger), through the wheel-limit guard (:class:`omr_gym.guard.GuardedAgent`)
            if ``guard``.
        guard: see ``learner``.
        gamma: discount of the returns-to-go.
        return_horizon: steps at the end of a cut-off episode whose return-to-go is unknown (NaN).
        env_kwargs: further keyword arguments of the env (``wheel_penalty``); a task's own
            ``env_kwargs`` (its perturbation) are added to them.
        pool: the processes of :func:`worker_pool` to run in (None: ``workers`` new ones, or
            this process for ``workers`` <= 1).
        history: D > 0: the envs observe the extended observation and the last D commands sent
            (:class:`omr_gym.history.CommandHistory`; ``observation`` is then ignored).
        design: with ``history``, the observation also holds the plant's design constants
            (``CommandHistory(..., design=True)``).
        error_history: with ``history``, the observation also holds the measured errors of the
            last K sampling instants (``CommandHistory(..., error_history=K)``).
        expert_wrapper: a picklable ``(expert, env) -> labeller`` applied to the expert in each
            worker (the training harness's delay-compensated expert); None: the expert itself.
        action_noise: sigma in m/s of Gaussian noise on the expert's u_R when it drives
            (:class:`NoisyExpert`; the labels stay the expert's); 0: none.

    Returns:
        The samples of every task, in task order (``episode_costs``: one per task).
    """
    jobs = [
        _Job(
            t,
            Expert.parse(expert),
            observation,
            dict(env_kwargs or {}),
            learner,
            guard,
            gamma,
            return_horizon,
            history,
            expert_wrapper,
            action_noise,
            design,
            error_history,
        )
        for t in tasks
    ]
    chunksize = max(1, len(jobs) // (4 * workers))
    if pool is not None:
        results = pool.map(_rollout, jobs, chunksize=chunksize)
    elif workers <= 1:
        results = [_rollout(job) for job in jobs]
    else:
        with worker_pool(workers) as own:
            results = own.map(_rollout, jobs, chunksize=chunksize)
    return Demonstrations.concatenate(results)


@dataclass(frozen=True)
class _Targets:
    """The fit's tensors: observations, labels, limits, returns and where the returns are known."""

    obs: torch.Tensor
    labels: torch.Tensor
    limits: torch.Tensor
    returns: torch.Tensor
    has_return: torch.Tensor


def _targets(data: Demonstrations, label_margin: float, device: torch.device) -> _Targets:
    """The labels ``min(u_expert, (1 - label_margin) * limit)`` and the other targets as tensors."""
    import torch  # torch: only the fit needs it, not the demonstration workers

    if not 0.0 <= label_margin < 1.0:
        raise ValueError(f"label_margin must be in [0, 1), got {label_margin!r}")
    limits = data.limit_array()
    labels = np.minimum(data.actions, (1.0 - label_margin) * limits)

    def column(values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(values, dtype=torch.float32, device=device).reshape(-1, 1)

    return _Targets(
        obs=torch.as_tensor(data.observations, dtype=torch.float32, device=device),
        labels=column(labels),
        limits=column(np.minimum(limits, 1e6)),
        returns=column(np.nan_to_num(data.returns)),
        has_return=torch.as_tensor(np.isfinite(data.returns), device=device).reshape(-1, 1),
    )


def _batch_loss(
    policy: ActorCriticPolicy, t: _Targets, idx: torch.Tensor, limit_weight: float, value_weight: float
) -> tuple[torch.Tensor, float]:
    """The minibatch's training loss and its action MSE (the reported loss)."""
    import torch  # torch: only the fit needs it, not the demonstration workers

    features = policy.extract_features(t.obs[idx])
    latent_pi, latent_vf = policy.mlp_extractor(features)
    mean = policy.action_net(latent_pi)
    loss = torch.mean((mean - t.labels[idx]) ** 2)
    mse = float(loss.detach())
    if limit_weight > 0:
        loss = loss + limit_weight * torch.mean(torch.relu(mean - t.limits[idx]) ** 2)
    if value_weight > 0:
        mask = t.has_return[idx]
        if bool(mask.any()):
            value = policy.value_net(latent_vf)
            loss = loss + value_weight * torch.mean(((value - t.returns[idx]) ** 2)[mask])
    return loss, mse


def fit_policy(
    policy: ActorCriticPolicy,
    data: Demonstrations,
    epochs: int = 30,
    batch_size: int = 256,
    lr: float = 1e-3,
    value_weight: float = 0.5,
    seed: int = 0,
    log: Callable[[int, float], None] | None = None,
    label_margin: float = 0.0,
    limit_weight: float = 0.0,
) -> list[float]:
    """Fit ``policy``'s mean action to the expert's u_R by MSE (Adam, cosine decay).

    With ``value_weight`` > 0 the value head is fitted to the known discounted returns too,
    so that PPO starts with a critic for this policy.  Wheel limit: the labels are
    ``min(u_expert, (1 - label_margin) * limit)`` with ``limit`` the sample's largest
    feasible u_R (``data.limits``), so that the fit's error lands inside the limit rather
    than half of it over where the expert rides the limit; and ``limit_weight`` > 0 adds
    ``limit_weight * mean(max(0, mean_action - limit)^2)``, a one-sided penalty on
    predictions over the limit itself.

    Args:
        policy: an SB3 ``ActorCriticPolicy`` (its ``log_std`` is not trained).
        data: the samples.
        epochs: passes over the samples.
        batch_size: samples per Adam step.
        lr: Adam's initial learning rate (cosine decay to 0 over the epochs).
        value_weight: weight of the value loss (0: the value head is not fitted).
        seed: seeds torch and the minibatch order.
        log: called with (epoch, action loss) after each epoch.
        label_margin: in [0, 1), see above.
        limit_weight: see above.

    Returns:
        The action loss (MSE to the labels, (m/s)^2) per epoch.

    Raises:
        ValueError: ``label_margin`` outside [0, 1).
    """
    import torch  # torch: only the fit needs it, not the demonstration workers

    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    device = policy.device
    targets = _targets(data, label_margin, device)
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
            loss, mse = _batch_loss(policy, targets, idx, limit_weight, value_weight)
            total += mse * len(idx)
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        schedule.step()
        losses.append(total / n)
        if log is not None:
            log(epoch, losses[-1])
    policy.eval()
    return losses
