"""SB3 callbacks of the PPO stage: evaluation against MPC15, validation selection, checkpoints, a progress bar."""

from __future__ import annotations

import copy
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from tqdm import tqdm

from agents.policy import PolicyAgent
from harness.files import write_text_atomic
from harness.policy_eval import paper_episode

__all__ = ["EvaluateAgainstMPC", "PeriodicCheckpoint", "ProgressBar", "SelectOnValidation"]


class _Periodic(BaseCallback):
    """Calls :meth:`evaluate` at the first step, every ``every`` steps and at the end of training."""

    def __init__(self, every: int) -> None:
        super().__init__()
        self.every = every
        self._next = 0

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next = self.num_timesteps + self.every
            self.evaluate()
        return True

    def _on_training_end(self) -> None:
        self.evaluate()

    def evaluate(self) -> dict[str, Any]:
        """The periodic work; returns its record."""
        raise NotImplementedError


class EvaluateAgainstMPC(_Periodic):
    """The deterministic policy against MPC15 on the paper scenario, with and without the guard.

    It evaluates at the first step, every ``every`` steps and at the end; each result is
    appended to ``history``, written to ``evaluations_file`` (atomically) and logged to
    TensorBoard as ``eval/*``.

    Args:
        every: PPO steps between evaluations.
        observation: the policy's observation variant.
        guard: whether the policy acts through the wheel-limit guard.
        evaluations_file: the JSON file of the history.
        reference: MPC15 on the paper scenario (:func:`harness.policy_eval.mpc_reference`),
            or None (no ratios).
        history: earlier evaluations of the run (continued on resume).
        metadata: what :class:`agents.policy.PolicyAgent` needs beyond the variant
            (``design_context``).
    """

    def __init__(
        self,
        every: int,
        observation: str,
        guard: bool,
        evaluations_file: Path,
        reference: dict[str, Any] | None,
        history: list[dict[str, Any]],
        metadata: dict[str, Any] | None = None,
    ) -> None:
        super().__init__(every)
        self.metadata = dict(metadata or {})
        self.observation = observation
        self.guard = guard
        self.evaluations_file = evaluations_file
        self.reference = reference
        self.history = history

    def evaluate(self) -> dict[str, Any]:
        """Evaluate the model now; returns the new history entry."""
        result = paper_episode(PolicyAgent(self.model, self.observation, self.guard, self.metadata), self.observation)
        raw = paper_episode(PolicyAgent(self.model, self.observation, False, self.metadata), self.observation)
        entry = {
            "timesteps": int(self.num_timesteps),
            **result,
            "unguarded": {k: raw[k] for k in ("cost", "travel", "saturated")},
        }
        self.logger.record("eval/paper_cost", result["cost"])
        self.logger.record("eval/paper_saturated_steps", result["saturated"])
        self.logger.record("eval/paper_saturated_steps_unguarded", raw["saturated"])
        if self.reference is not None:
            entry["cost_ratio_mpc15"] = result["cost"] / self.reference["cost"]
            entry["travel_ratio_mpc15"] = result["travel"] / self.reference["travel"]
            entry["unguarded"]["cost_ratio_mpc15"] = raw["cost"] / self.reference["cost"]
            self.logger.record("eval/cost_ratio_mpc15", entry["cost_ratio_mpc15"])
            self.logger.record("eval/travel_ratio_mpc15", entry["travel_ratio_mpc15"])
            self.logger.record("eval/cost_ratio_mpc15_unguarded", entry["unguarded"]["cost_ratio_mpc15"])
        self.history.append(entry)
        write_text_atomic(self.evaluations_file, json.dumps(self.history, indent=2))
        return entry


class SelectOnValidation(_Periodic):
    """Keep the policy weights with the lowest validation score; the model ends with them.

    It scores the policy at the first step (before any update: the starting policy), every
    ``every`` steps and at the end of training, with ``score(model.policy)`` (a dict with
    ``"cost"``, lower is better; :func:`harness.validation_set.validation_cost`), keeps a copy of
    the weights of the best one (the earliest on a tie), writes every score to
    ``scores_file`` (atomically) and logs ``validation/cost``.  At the end of training the
    policy's weights are those of the best score.  A resumed run selects afresh, among the
    checkpoint's weights and the later ones.

    Args:
        every: PPO steps between scores.
        score: the validation score of a policy.
        scores_file: the JSON file of the scores.
    """

    def __init__(self, every: int, score: Callable[[Any], dict[str, Any]], scores_file: Path) -> None:
        super().__init__(every)
        self.score = score
        self.scores_file = scores_file
        self.scores: list[dict[str, Any]] = []
        self.best: dict[str, Any] | None = None
        self._best_state: dict[str, Any] | None = None

    def _on_training_end(self) -> None:
        super()._on_training_end()
        if self._best_state is not None:
            self.model.policy.load_state_dict(self._best_state)
        write_text_atomic(self.scores_file, json.dumps({"scores": self.scores, "selected": self.best}, indent=2))

    def evaluate(self) -> dict[str, Any]:
        """Score the policy now (keeping its weights if best); returns the entry."""
        entry = {"timesteps": int(self.num_timesteps), **self.score(self.model.policy)}
        self.logger.record("validation/cost", entry["cost"])
        self.scores.append(entry)
        if self.best is None or entry["cost"] < self.best["cost"]:
            self.best = entry
            self._best_state = copy.deepcopy(self.model.policy.state_dict())
        write_text_atomic(self.scores_file, json.dumps({"scores": self.scores, "selected": self.best}, indent=2))
        return entry


class PeriodicCheckpoint(BaseCallback):
    """``<folder>/ppo_<steps>_steps.zip`` whenever the step count reaches a multiple of ``every``.

    ``save(model, path)`` writes the file; it must be atomic and stamp the metadata
    (:func:`agents.policy.save_policy`), so that every checkpoint loads with
    :meth:`agents.policy.PolicyAgent.load` and an interrupt never leaves a partial one.
    The multiples count from step 0, also on a resumed run.

    Args:
        every: PPO steps between checkpoints.
        folder: where the checkpoints go.
        save: the saving function.
    """

    def __init__(self, every: int, folder: Path, save: Callable[[BaseAlgorithm, Path], Path]) -> None:
        super().__init__()
        self.every = every
        self.folder = folder
        self.save = save
        self._next = every

    def _on_training_start(self) -> None:
        self._next = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next:
            self._next = (self.num_timesteps // self.every + 1) * self.every
            path = self.save(self.model, self.folder / f"ppo_{self.num_timesteps}_steps.zip")
            print(f"checkpoint: {path}", flush=True)
        return True


class ProgressBar(BaseCallback):
    """A tqdm bar of the PPO steps up to ``total`` on stdout (``enabled`` False: none)."""

    def __init__(self, total: int, enabled: bool = True) -> None:
        super().__init__()
        self.total = total
        self.enabled = enabled
        self.bar: Any = None

    def _on_training_start(self) -> None:

        self.bar = tqdm(
            total=self.total,
            initial=self.model.num_timesteps,
            desc="PPO",
            unit="step",
            disable=not self.enabled,
            file=sys.stdout,
            mininterval=0.1 if sys.stdout.isatty() else 10.0,
        )

    def _on_step(self) -> bool:
        self.bar.update(self.model.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.close()

    def close(self) -> None:
        """Close the bar (also after an interrupt, when SB3 does not end the training)."""
        if self.bar is not None:
            self.bar.close()
            self.bar = None
