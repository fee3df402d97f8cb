"""The training pipeline behind ``train.py``.

Run directory, demonstrations -> behaviour cloning -> DAgger, PPO on the batched env,
checkpoints, resume, the final evaluation.

Stages (each optional): MPC demonstrations over random starts on the chosen paths ->
behaviour cloning of the PPO policy's mean action (and its critic) -> DAgger rounds (the
MPC labels the states the cloned policy visits) -> PPO on the batched env
(:class:`~omr_gym.vector_env.OMRPathFollowVectorEnv` through :class:`omr_gym.sb3.SB3VecEnv`).

Wheel limit: the cloning labels are ``min(u_expert, (1 - label_margin) * max_feasible_speed)``
so that the raw network, not only the wheel-limit guard, keeps every wheel within q_max
where the MPC rides the limit; PPO trains on the truthful env (no guard, by default).

A run directory ``runs/<env>__ppo__s<seed>__<time>`` holds ``args.json``, the BC model
``bc_omr.zip``, the final ``ppo_omr.zip``, ``checkpoints/``, the TensorBoard log ``tb/``,
``evaluations.json`` (the deterministic policy against MPC15 on the paper scenario, every
``eval_freq`` steps), ``validation.json`` (the validation scores: the run ends with the best
scored weights, :mod:`harness.validation_set`) and ``wall_time.txt``.  Every model file is written atomically and
carries the metadata that :meth:`agents.policy.PolicyAgent.load` needs; an interrupt
during PPO saves ``checkpoints/ppo_interrupted_<steps>_steps.zip`` and re-raises
``KeyboardInterrupt``.  No observation normalisation is used (the observation is bounded
and of unit scale), so there are no normalisation statistics to save.

Seeds: the evaluation protocol uses ``reset(seed=0..19)``; training draws its starts and
random curves from seeds >= 100000 only, so evaluation starts are never trained on.

Domain randomisation (``--perturbation PRESET --perturbation-scales K1 K2 ...``): the
demonstration and DAgger episodes and PPO's sub-envs are spread round-robin over the
scales (:func:`scale_of`); PPO's env is one batched env per scale side by side
(:class:`harness.dr_env.ConcatVecEnv`).  With ``--observation extended+history`` every env
observes the extended values and the last D commands sent, D the largest delay over the
scales (:class:`omr_gym.history.CommandHistory`, :class:`harness.dr_env.VecCommandHistory`),
and the saved models record D (``history_length``) and the perturbation
(``perturbation``: preset, scales, delays).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from agents.bc import Demonstrations, Task, collect, fit_policy, make_path_spec, worker_pool
from agents.mlp import numpy_mlp
from agents.model_files import saved_timesteps
from agents.oracle import delay_compensated
from agents.policy import PolicyAgent, save_policy
from harness import signals
from harness.callbacks import EvaluateAgainstMPC, PeriodicCheckpoint, ProgressBar, SelectOnValidation
from harness.dr_env import ConcatVecEnv, VecCommandHistory
from harness.files import os_error_text, write_text_atomic
from harness.policy_eval import mpc_reference, paper_episode, paper_line
from harness.train_options import Activation, OptionsError, TrainOptions, path_counts
from harness.validation_set import validation_cost
from omr_gym import ENV_ID
from omr_gym.history import design_values
from omr_gym.sb3 import SB3VecEnv, SB3WheelLimitGuard
from omr_gym.vector_env import OMRPathFollowVectorEnv

__all__ = [
    "DAGGER_SEED",
    "DEMO_SEED",
    "PPO_SEED",
    "Resume",
    "RunDirError",
    "behaviour_cloning",
    "keep_model",
    "make_vec_env",
    "prepare_resume",
    "resume",
    "scale_of",
    "train",
]

DEMO_SEED, DAGGER_SEED, PPO_SEED = 100_000, 200_000, 300_000
_ACTIVATIONS = {Activation.RELU: torch.nn.ReLU, Activation.TANH: torch.nn.Tanh}


def _say(message: str) -> None:
    print(message, flush=True)


# ------------------------------------------------------------------------------ building blocks
def scale_of(options: TrainOptions, k: int) -> float:
    """The perturbation scale of episode or sub-env ``k`` (:meth:`TrainOptions.scale_of`)."""
    return options.scale_of(k)


def tasks(options: TrainOptions, episodes: int, seed0: int) -> list[Task]:
    """``episodes`` tasks of ``bc_steps`` steps on the path distribution, seeds from ``seed0``."""
    specs = path_counts(options.paths, episodes)
    return [
        Task(spec, seed0 + k, options.bc_steps, tuple(sorted(options.env_kwargs(scale_of(options, k)).items())))
        for k, spec in enumerate(specs)
    ]


def perturbation_record(options: TrainOptions) -> dict[str, Any]:
    """What the saved models record of the training env's perturbation (``perturbation``)."""
    return {
        "preset": options.perturbation.value,
        "scales": list(options.perturbation_scales),
        "delays": list(options.delays()),
    }


def make_vec_env(options: TrainOptions) -> VecEnv:
    """PPO's training env: the batched env on the path distribution, seeded from ``PPO_SEED``.

    Sub-env i on path ``path_counts(...)[i]`` at scale :func:`scale_of` (i); each scale's
    sub-envs are one batched env, the groups side by side in a
    :class:`~harness.dr_env.ConcatVecEnv` (one group without domain randomisation), seeded
    ``PPO_SEED + 1000 * seed + i`` also when SB3 re-seeds it with the model's seed (which
    would otherwise reset sub-env i with seed i, an evaluation start), behind
    :class:`~harness.dr_env.VecCommandHistory` with the history observation.
    """
    specs = path_counts(options.paths, options.num_envs)
    history = options.observed_history()
    observation = "extended" if history else options.observation.value
    parts: list[VecEnv] = []
    for scale, idx in options.scale_groups(options.num_envs).items():
        venv = OMRPathFollowVectorEnv(
            num_envs=len(idx),
            paths=[make_path_spec(specs[i]) for i in idx],
            observation=observation,
            wheel_penalty=options.wheel_penalty,
            **options.env_kwargs(scale),
        )
        part: VecEnv = SB3VecEnv(venv, info_keys=("saturated",))
        parts.append(SB3WheelLimitGuard(part) if options.ppo_guard else part)
    env: VecEnv = ConcatVecEnv(parts, seed_base=PPO_SEED)
    env.seed(options.seed)
    if history:
        configs = env.get_attr("config")
        design = np.stack([design_values(c) for c in configs]) if options.design_context else None
        env = VecCommandHistory(env, history, configs[0].u_max, design, options.error_history)
    return env


def make_ppo(options: TrainOptions, env: VecEnv, run_dir: Path) -> PPO:
    """A new PPO model with the options' hyperparameters (TensorBoard log in ``run_dir/tb``)."""
    policy_kwargs = {
        "log_std_init": options.log_std_init,
        "activation_fn": _ACTIVATIONS[options.activation],
        "net_arch": {"pi": list(options.net_arch), "vf": list(options.net_arch)},
    }
    return PPO(
        "MlpPolicy",
        env,
        learning_rate=options.learning_rate,
        n_steps=options.n_steps,
        batch_size=options.batch_size,
        n_epochs=options.n_epochs,
        clip_range=options.clip_range,
        gamma=options.gamma,
        gae_lambda=options.gae_lambda,
        ent_coef=0.0,
        policy_kwargs=policy_kwargs,
        tensorboard_log=str(run_dir / "tb"),
        seed=options.seed,
        device="cpu",
        verbose=0,
    )


def policy_metadata(options: TrainOptions) -> dict[str, Any]:
    """What the saved models record of the observation beyond its variant (design constants, error history)."""
    record: dict[str, Any] = {"design_context": True} if options.design_context else {}
    if options.error_history:
        record["error_history"] = options.error_history
    return record


def policy_agent(model: BaseAlgorithm, options: TrainOptions, guard: bool | None = None) -> PolicyAgent:
    """The model as an agent (with the options' guard unless ``guard`` is given)."""
    guard = options.guard if guard is None else guard
    return PolicyAgent(model, options.observation.value, guard, policy_metadata(options))


def save_stage(model: BaseAlgorithm, path: Path, options: TrainOptions, stage: str, **metadata: Any) -> Path:
    """:func:`agents.policy.save_policy` with the run's observation, guard, step count and options."""
    metadata = {**policy_metadata(options), **metadata}
    if options.randomised:
        metadata = {"perturbation": perturbation_record(options), **metadata}
    return save_policy(
        model,
        path,
        options.observation.value,
        options.guard,
        stage=stage,
        timesteps=int(model.num_timesteps),
        args=options.to_json(),
        **metadata,
    )


def report_paper(label: str, model: BaseAlgorithm, options: TrainOptions, reference: dict[str, Any] | None) -> None:
    """Print ``label`` and the policy's paper-scenario result with and without the guard."""
    guarded = paper_episode(policy_agent(model, options), options.observation.value)
    raw = paper_episode(policy_agent(model, options, guard=False), options.observation.value)
    _say(f"{label} {paper_line(guarded, reference)}; without the guard: {paper_line(raw, reference)}")


def reference_or_none(options: TrainOptions) -> dict[str, Any] | None:
    """MPC15 on the paper scenario, or None when the MPC (CasADi) is not available."""
    try:
        reference = mpc_reference(options.observation.value)
    except ImportError:
        _say("agents.mpc not available: evaluations without the MPC reference")
        return None
    _say(
        f"MPC15 on the paper scenario: cost {reference['cost']:.4f}, travel {reference['travel']:.4f} m, "
        f"{reference['saturated']} saturated steps"
    )
    return reference


# ------------------------------------------------------------------------------ BC and DAgger
def behaviour_cloning(model: PPO, options: TrainOptions) -> dict[str, Any]:
    """Demonstrations, the supervised fit and the DAgger rounds on ``model.policy``.

    Returns:
        The record stored with ``bc_omr.zip`` (sample counts, losses, learner costs).
    """
    with contextlib.ExitStack() as stack:
        with signals.blocked():  # the workers start deaf to signals until worker_init
            # One set of processes: each compiles the MPC once per path.
            pool = stack.enter_context(worker_pool(options.workers, signals.worker_init, (os.getpid(),)))
        return _behaviour_cloning(model, options, pool)


def _behaviour_cloning(model: PPO, options: TrainOptions, pool: Any) -> dict[str, Any]:
    t0 = time.perf_counter()
    demo = tasks(options, options.bc_episodes, DEMO_SEED + 1000 * options.seed)
    data = _collect(options, demo, pool=pool)
    _say(
        f"demonstrations: {len(demo)} {options.expert.value} episodes, {len(data)} samples, "
        f"{time.perf_counter() - t0:.1f} s"
    )
    record: dict[str, Any] = {
        "demonstrations": {"episodes": len(demo), "samples": len(data), "seconds": time.perf_counter() - t0}
    }
    losses = _fit(model, options, data, seed=options.seed)
    _say(f"BC fit: MSE {losses[0]:.3e} -> {losses[-1]:.3e} (m/s)^2")
    record["bc_loss"] = [losses[0], losses[-1]]
    for r in range(options.dagger_rounds):
        t0 = time.perf_counter()
        visited = tasks(options, options.dagger_episodes, DAGGER_SEED + 10_000 * r + 1000 * options.seed)
        new = _collect(options, visited, learner=model, pool=pool)
        data = Demonstrations.concatenate([data, new])
        # DAgger's learner returns are those of the learner, not the expert: no value targets.
        data.returns[-len(new) :] = np.nan
        losses = _fit(model, options, data, seed=options.seed + r + 1)
        _say(
            f"DAgger round {r + 1}: learner episode cost {new.episode_costs.mean():.3f} (mean), "
            f"{len(data)} samples, MSE {losses[-1]:.3e}, {time.perf_counter() - t0:.1f} s"
        )
        record[f"dagger_{r + 1}"] = {"learner_cost": float(new.episode_costs.mean()), "mse": losses[-1]}
    return record


def _collect(options: TrainOptions, jobs: list[Task], learner: PPO | None = None, pool: Any = None) -> Demonstrations:
    return collect(
        jobs,
        options.expert,
        options.observation.value,
        options.workers,
        learner=None if learner is None else numpy_mlp(learner.policy),
        guard=options.guard,
        gamma=options.gamma,
        env_kwargs={"wheel_penalty": options.wheel_penalty},
        pool=pool,
        history=options.observed_history(),
        expert_wrapper=delay_compensated if options.expert_lookahead else None,
        action_noise=options.demo_noise if learner is None else 0.0,
        design=options.design_context,
        error_history=options.error_history,
    )


def _fit(model: PPO, options: TrainOptions, data: Demonstrations, seed: int) -> list[float]:
    return fit_policy(
        model.policy,
        data,
        epochs=options.bc_epochs,
        batch_size=options.bc_batch_size,
        lr=options.bc_learning_rate,
        seed=seed,
        label_margin=options.label_margin,
        limit_weight=options.limit_weight,
    )


# ------------------------------------------------------------------------------ PPO
def train_ppo(
    model: PPO, options: TrainOptions, run_dir: Path, reference: dict[str, Any] | None, history: list[dict[str, Any]]
) -> None:
    """PPO up to ``options.total_timesteps`` with evaluations, checkpoints and a progress bar.

    Raises:
        KeyboardInterrupt: after saving ``checkpoints/ppo_interrupted_<steps>_steps.zip``.
    """
    remaining = options.total_timesteps - model.num_timesteps
    if remaining <= 0:
        return
    progress = ProgressBar(options.total_timesteps, options.progress)
    callbacks = [
        EvaluateAgainstMPC(
            options.eval_freq,
            options.observation.value,
            options.guard,
            run_dir / "evaluations.json",
            reference,
            history,
            policy_metadata(options),
        ),
        PeriodicCheckpoint(
            options.checkpoint_freq, run_dir / "checkpoints", lambda m, path: save_stage(m, path, options, "checkpoint")
        ),
        progress,
    ]
    if options.validation_episodes > 0:
        callbacks.insert(
            1,
            SelectOnValidation(
                options.eval_freq,
                lambda policy: validation_cost(
                    policy, options, options.validation_episodes, options.validation_far_share
                ),
                run_dir / "validation.json",
            ),
        )
    try:
        _say(f"PPO: from step {model.num_timesteps} to {options.total_timesteps}")
        model.learn(remaining, callback=callbacks, reset_num_timesteps=model.num_timesteps == 0, tb_log_name="ppo")
    except KeyboardInterrupt:
        progress.close()
        path = run_dir / "checkpoints" / f"ppo_interrupted_{model.num_timesteps}_steps.zip"
        save_stage(model, path, options, "interrupted")
        _say(f"\ninterrupted: checkpoint {path}; continue with --resume {path}")
        raise


# ------------------------------------------------------------------------------ runs
def create_run_dir(options: TrainOptions) -> Path:
    """A new ``<output_dir>/<env>__ppo__s<seed>__<time>`` holding ``args.json``."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    run_dir = Path(options.output_dir) / f"{ENV_ID}__ppo__s{options.seed}__{stamp}"
    run_dir.mkdir(parents=True, exist_ok=False)
    write_text_atomic(run_dir / "args.json", json.dumps(options.to_json(), indent=2))
    return run_dir


def train(options: TrainOptions) -> Path:
    """Run the pipeline in a new run directory; returns it (the final model is ``ppo_omr.zip``).

    Raises:
        KeyboardInterrupt: SIGINT or SIGTERM (:class:`harness.signals.Interrupted`; during
            PPO, after saving a checkpoint to resume from).
        RunDirError: the run directory could not take a file (the model is kept elsewhere).
    """
    start = time.perf_counter()
    with _disk_errors_as(f"cannot create a run directory in {options.output_dir}"):
        run_dir = create_run_dir(options)
    _say(f"run directory: {run_dir}")
    with _keeping_model(options, run_dir, start) as kept:
        model = kept["model"] = _start(options, run_dir)
        if options.bc_episodes > 0:
            record = behaviour_cloning(model, options)
            save_stage(model, run_dir / "bc_omr.zip", options, "bc", **record)
        reference = reference_or_none(options)
        if options.bc_episodes > 0:
            report_paper("BC policy on the paper scenario:", model, options, reference)
        train_ppo(model, options, run_dir, reference, [])
        _finish(model, options, run_dir, reference)
    return run_dir


@contextlib.contextmanager
def _keeping_model(options: TrainOptions, run_dir: Path, start: float) -> Iterator[dict[str, PPO]]:
    """The training stages' frame: a full disk keeps the model (``kept["model"]``) elsewhere.

    An ``OSError`` of a full or vanishing disk, once the model exists, becomes
    :func:`keep_model`'s error (the model saved where it fits, named in the message); the
    wall time is written in every case.
    """
    kept: dict[str, PPO] = {}
    try:
        yield kept
    except OSError as exc:
        if "model" not in kept or not _disk_error(exc):
            raise
        raise keep_model(kept["model"], options, run_dir, exc) from exc
    finally:
        _wall_time(run_dir, start)


def _start(options: TrainOptions, run_dir: Path) -> PPO:
    """A new PPO model on a new training env, torch seeded first (the shipped run's order)."""
    torch.set_num_threads(1)
    torch.manual_seed(options.seed)
    return make_ppo(options, make_vec_env(options), run_dir)


def _finish(model: PPO, options: TrainOptions, run_dir: Path, reference: dict[str, Any] | None) -> None:
    final = save_stage(model, run_dir / "ppo_omr.zip", options, "ppo")
    report_paper(f"final policy {final}: paper", model, options, reference)


def _wall_time(run_dir: Path, start: float) -> None:
    elapsed = time.perf_counter() - start
    try:
        write_text_atomic(run_dir / "wall_time.txt", f"{elapsed:.1f}\n")
    except OSError as exc:  # a full disk: the error that led here is the one to report
        if not _disk_error(exc):
            raise
    _say(f"elapsed wall time: {elapsed:.1f} s ({elapsed / 60:.1f} min)")


# ------------------------------------------------------------------------------ a full disk
#: The errors of a full, read-only, failing or vanished disk (a write that could not be done).
DISK_ERRORS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EIO, errno.ENOENT, errno.ESTALE})
#: The prefix of the folder under $TMPDIR that keeps the model when the run directory refuses it.
KEPT_PREFIX = "omr-train-kept-"


class RunDirError(RuntimeError):
    """The run directory could not take a file; the message (one line) names it and where the model is kept.

    Attributes:
        kept: the checkpoint kept under $TMPDIR (``--resume`` continues it), or None.
    """

    def __init__(self, message: str, kept: Path | None = None) -> None:
        super().__init__(message)
        self.kept = kept


def _disk_error(exc: OSError) -> bool:
    return exc.errno in DISK_ERRORS


@contextlib.contextmanager
def _disk_errors_as(what: str, then: str = "") -> Iterator[None]:
    """A full or vanished disk inside becomes a one-line :class:`RunDirError`: ``what``, the cause, ``then``."""
    try:
        yield
    except OSError as exc:
        if not _disk_error(exc):
            raise
        raise RunDirError(f"{what}: {os_error_text(exc)}{then}") from exc


def keep_model(model: BaseAlgorithm, options: TrainOptions, run_dir: Path, exc: OSError) -> RunDirError:
    """Save ``model`` as a resumable run in a new folder under $TMPDIR; the error that names it.

    The folder holds ``args.json`` and ``checkpoints/ppo_kept_<steps>_steps.zip``, so that
    ``train.py --resume`` continues the model there.

    Args:
        model: the model to keep.
        options: the run's options.
        run_dir: the run directory that refused a file.
        exc: the error.
    """
    message = f"cannot write into {run_dir} ({os_error_text(exc)})"
    steps = int(model.num_timesteps)
    try:
        folder = Path(tempfile.mkdtemp(prefix=KEPT_PREFIX))
        write_text_atomic(folder / "args.json", json.dumps(options.to_json(), indent=2))
        kept = save_stage(model, folder / "checkpoints" / f"ppo_kept_{steps}_steps.zip", options, "kept")
    except OSError as again:
        where = tempfile.gettempdir()
        return RunDirError(f"{message}; nor could the model be kept in {where} ({os_error_text(again)})")
    return RunDirError(f"{message}; the model at step {steps} is kept in {kept} (--resume {kept} continues it)", kept)


# ------------------------------------------------------------------------------ resume
@dataclass(frozen=True)
class Resume:
    """A validated resume.

    Attributes:
        checkpoint: the model zip to continue from.
        run_dir: its run directory.
        timesteps: its step count.
        options: the run's own options, with the new total.
    """

    checkpoint: Path
    run_dir: Path
    timesteps: int
    options: TrainOptions


def prepare_resume(checkpoint: str | Path, total_timesteps: int | None = None, progress: bool | None = None) -> Resume:
    """Check a resume before any work: the checkpoint, its run's ``args.json`` and the budget.

    Args:
        checkpoint: a model zip of a run (in its ``checkpoints/`` folder or the run directory).
        total_timesteps: the new total of PPO steps (None: the run's own).
        progress: show progress bars (None: as the run did).

    Raises:
        OptionsError: a missing or damaged file, bad saved options, or a total below the
            checkpoint's step count.
    """
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise OptionsError("resume", f"resume: no checkpoint file at {checkpoint}")
    try:
        steps = saved_timesteps(checkpoint)
    except ValueError as exc:
        raise OptionsError("resume", f"resume: {exc}") from None
    run_dir = checkpoint.parent.parent if checkpoint.parent.name == "checkpoints" else checkpoint.parent
    saved = _saved_options(run_dir)
    total = saved.total_timesteps if total_timesteps is None else total_timesteps
    if total < steps:
        given = f"total_timesteps {total}" if total_timesteps is not None else f"the run's total of {total} steps"
        raise OptionsError(
            "total_timesteps",
            f"{given} is below the checkpoint's {steps} steps; give a larger --total-timesteps to continue",
        )
    changes: dict[str, Any] = {"total_timesteps": total, "resume": str(checkpoint)}
    if progress is not None:
        changes["progress"] = progress
    return Resume(checkpoint, run_dir, steps, dataclasses.replace(saved, **changes))


def _saved_options(run_dir: Path) -> TrainOptions:
    args_file = run_dir / "args.json"
    try:
        saved = json.loads(args_file.read_text())
    except (OSError, ValueError) as exc:
        raise OptionsError("resume", f"resume: cannot read the run's options {args_file}: {exc}") from None
    try:
        return TrainOptions.from_json(saved)
    except OptionsError as exc:
        raise OptionsError("resume", f"resume: {args_file}: {exc}") from None


def resume(plan: Resume) -> Path:
    """Continue a run from its checkpoint up to ``plan.options.total_timesteps``; returns the run directory.

    ``args.json`` records the new total and, under ``extra["resumed"]``, each resume.

    Raises:
        KeyboardInterrupt: Ctrl-C (during PPO, after saving a checkpoint to resume from).
    """
    start = time.perf_counter()
    options, run_dir = plan.options, plan.run_dir
    resumed = [
        *options.extra.get("resumed", []),
        {"checkpoint": str(plan.checkpoint), "timesteps": plan.timesteps, "total_timesteps": options.total_timesteps},
    ]
    options = dataclasses.replace(options, extra={**options.extra, "resumed": resumed})
    with _disk_errors_as(f"cannot write {run_dir / 'args.json'}", "; nothing trained"):
        write_text_atomic(run_dir / "args.json", json.dumps(options.to_json(), indent=2))
    _say(f"run directory: {run_dir}; resuming from step {plan.timesteps} of {options.total_timesteps}")
    with _keeping_model(options, run_dir, start) as kept:
        torch.set_num_threads(1)
        torch.manual_seed(options.seed)
        model = kept["model"] = PPO.load(str(plan.checkpoint), env=make_vec_env(options), device="cpu")
        evaluations = run_dir / "evaluations.json"
        history = json.loads(evaluations.read_text()) if evaluations.is_file() else []
        reference = reference_or_none(options)
        train_ppo(model, options, run_dir, reference, history)
        _finish(model, options, run_dir, reference)
    return run_dir
