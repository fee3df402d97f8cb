"""Agents ranked two ways under the wheel limit: within the limit, and raw.

The robot clips a commanded wheel speed over its limit (clip saturation): that is its
physics, and an agent may lean on it.  A comparison "under wheel limits" whose winner wins by
commanding wheels over the limit is not like for like, so every agent comparison of the
project (the ``--policy/--agent`` scores, the robustness table, the baselines table) ranks
twice:

- **within the limit**: an agent that commanded a wheel over the limit it knows (q_max,
  through ``info["max_feasible_speed"]``) on any of the starts is scored behind the
  wheel-limit guard (:class:`omr_gym.guard.GuardedAgent`: u_R clamped to the largest feasible
  speed) and marked *guarded*; an agent that never did is scored as it is (the guard would
  change none of its steps);
- **raw**: every agent as it acts, with its violations (steps with a commanded wheel over the
  limit) and the integral of their excess (``limit_excess``, m/s x s) shown.

On a perturbed robot the true limit (its battery sag) is lower than the one the controller
knows: the guard keeps the commanded wheels within the known limit only, and the violations
of the TRUE limit remain, shown in both rankings.

Agents whose episodes all ran their time come first, by mean episode cost; an agent with an
episode that left the path (its cost covers fewer steps) comes after them, by cost too.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ["GUARDED_MARK", "RAW_NOTE", "WITHIN_LIMIT_NOTE", "Standing", "rank"]

#: What a guarded agent's name carries in a within-the-limit table.
GUARDED_MARK = " (guarded)"
#: The tables' explanations, the same in every report.
WITHIN_LIMIT_NOTE = (
    "Within the wheel limit: an agent that commanded a wheel over the limit it knows (q_max) on any of these "
    "starts is scored behind the wheel-limit guard (omr_gym.guard.GuardedAgent: u_R clamped to the largest "
    "feasible speed) and marked 'guarded'; the others as they act (the guard would change none of their steps)."
)
RAW_NOTE = (
    "Raw: every agent as it acts; the robot clips the wheels commanded over its limit (legal physics, but an "
    "agent that wins by it does not win under the limit)."
)


@dataclass(frozen=True)
class Standing:
    """One agent in a ranking.

    Attributes:
        name: the agent.
        cost: the mean episode cost it is ranked by.
        guarded: scored behind the wheel-limit guard.
        ended_early: its episodes that left the path.
    """

    name: str
    cost: float
    guarded: bool = False
    ended_early: int = 0

    @property
    def label(self) -> str:
        """The name, with :data:`GUARDED_MARK` when guarded."""
        return self.name + GUARDED_MARK if self.guarded else self.name


def rank(standings: Sequence[Standing]) -> list[Standing]:
    """The standings best first: every episode run to its end before any that left the path, then by cost.

    Ties keep the given order.
    """
    return sorted(standings, key=lambda s: (s.ended_early > 0, s.cost))
