"""The named evaluation suites and the reset-seed grammar, defined once.

A suite is a set of starts, (path, reset seed) pairs, on one robot (a perturbation preset at
a scale), and the agent every other one is paired with on those starts:

========== ============================================ ===================== =============
name       starts                                       robot                 reference
========== ============================================ ===================== =============
paper      the paper's start on the figure-eight        nominal               MPC15
heldout    reset seeds 0..19 on each of eight, circle   nominal               MPC15
           and random (60 starts)
mild       reset seeds 0..49 on eight and random        ``"mild"``            MPC15
realistic  reset seeds 0..49 on eight and random        ``"realistic"``       MPC15
harsh      reset seeds 0..49 on eight and random        ``"harsh"``           MPC15
========== ============================================ ===================== =============

The held-out starts are never a training reset: ``train.py`` and PPO-DR draw their training
and validation starts from seeds 100000 and up, and the rl-zoo3 recipes seed their sub-envs
with 1000 + i (``harness.baselines.train_seed``).  ``heldout`` is the protocol of the
baselines table (:mod:`harness.baselines`), the perturbed suites that of the robustness table
(docs/robustness.md, "Results: the realistic robot, 50 held-out starts").

:func:`parse_seeds` is the grammar of ``evaluate.py --seeds``: ``N`` (the seeds 0..N-1; 0 is
the paper's start), ``A-B`` (an inclusive range) or ``a,b,c`` (a list).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from omr_gym.validation import non_negative_int

__all__ = [
    "HELD_OUT_PATHS",
    "HELD_OUT_SEEDS",
    "ROBUSTNESS_PATHS",
    "ROBUSTNESS_SEEDS",
    "SUITES",
    "SUITE_CHOICES",
    "VALIDATION_SEED",
    "Suite",
    "parse_seeds",
    "seeds_text",
    "suite",
]

#: The paths of the held-out evaluation and its reset seeds (never a training reset seed).
HELD_OUT_PATHS: tuple[str, ...] = ("eight", "circle", "random")
HELD_OUT_SEEDS: tuple[int, ...] = tuple(range(20))
#: The first reset seed of the validation starts (model selection; never an evaluation start):
#: train.py's PPO validation (harness.validation_set) and the rl-zoo3 runs' checkpoint
#: selection (harness.baselines.VALIDATION_SEEDS) draw from here up.
VALIDATION_SEED = 400_000
#: The robustness table's paths and reset seeds (docs/robustness.md).
ROBUSTNESS_PATHS: tuple[str, ...] = ("eight", "random")
ROBUSTNESS_SEEDS: tuple[int, ...] = tuple(range(50))
#: The agent every suite pairs the others with: the paper's MPC, horizon 15, nominal model.
REFERENCE = "MPC15"

_SEEDS_GRAMMAR = (
    "seeds must be a non-negative integer N (the reset seeds 0..N-1; 0: the paper's start), an inclusive "
    "range A-B with A <= B, or a list a,b,c of distinct non-negative integers"
)


@dataclass(frozen=True)
class Suite:
    """A named set of starts on one robot (the module docstring).

    Attributes:
        name: the suite's name (``evaluate.py --suite NAME``).
        description: one line for the reports.
        paths: the paths, in order (path specs of :mod:`omr_gym.path_spec`).
        seeds: the reset seeds, the same on every path; empty for the paper's start.
        perturbation: the env's perturbation preset (docs/robustness.md).
        perturbation_scale: the env's perturbation scale.
        reference: the agent the others are paired with on the same starts.
    """

    name: str
    description: str
    paths: tuple[str, ...]
    seeds: tuple[int, ...] = ()
    perturbation: str = "nominal"
    perturbation_scale: float = 1.0
    reference: str = REFERENCE

    @property
    def starts(self) -> list[tuple[str, int | None]]:
        """Every (path, reset seed) pair, path by path; the seed is None for the paper's start."""
        seeds: tuple[int | None, ...] = self.seeds or (None,)
        return [(path, seed) for path in self.paths for seed in seeds]


def _perturbed(preset: str) -> Suite:
    return Suite(
        preset,
        f"the {preset!r} robot (docs/robustness.md), reset seeds 0..49 on eight and random, paired with MPC15",
        ROBUSTNESS_PATHS,
        ROBUSTNESS_SEEDS,
        perturbation=preset,
    )


#: Every named suite, by name.
SUITES: dict[str, Suite] = {
    "paper": Suite("paper", "the paper's start on the figure-eight (scenario 'paper')", ("eight",)),
    "heldout": Suite(
        "heldout",
        "the held-out starts: reset seeds 0..19 on each of eight, circle and random (never a training reset)",
        HELD_OUT_PATHS,
        HELD_OUT_SEEDS,
    ),
    **{preset: _perturbed(preset) for preset in ("mild", "realistic", "harsh")},
}
SUITE_CHOICES = ", ".join(SUITES)


def suite(name: Any) -> Suite:
    """The suite called ``name``.

    Raises:
        ValueError: an unknown name, naming the valid ones.
    """
    if isinstance(name, str) and name.strip().lower() in SUITES:
        return SUITES[name.strip().lower()]
    raise ValueError(f"unknown suite {name!r}; valid choices: {SUITE_CHOICES}")


def _distinct(seeds: Iterable[int], value: Any) -> tuple[int, ...]:
    out = tuple(seeds)
    if len(set(out)) != len(out):
        raise ValueError(f"{_SEEDS_GRAMMAR}, got {value!r} (a seed listed twice)")
    return out


def parse_seeds(value: Any) -> tuple[int, ...]:
    """The reset seeds of a ``--seeds`` value; empty for the paper's start.

    Args:
        value: an integer N (the seeds 0..N-1; 0 for none), a string ``"N"``, ``"A-B"``
            (A..B inclusive) or ``"a,b,c"``, or a sequence of seeds.

    Returns:
        The seeds, in the order given.

    Raises:
        ValueError: anything else (a boolean, a negative or fractional number, an empty or
            reversed range, a seed listed twice), in one line naming the grammar.
    """
    if isinstance(value, str):
        text = value.strip()
        if re.fullmatch(r"\d+", text):
            return tuple(range(int(text)))
        if m := re.fullmatch(r"(\d+)\s*-\s*(\d+)", text):
            first, last = int(m.group(1)), int(m.group(2))
            if first <= last:
                return tuple(range(first, last + 1))
        elif re.fullmatch(r"\d+(\s*,\s*\d+)+", text):
            return _distinct((int(s) for s in text.split(",")), value)
        raise ValueError(f"{_SEEDS_GRAMMAR}, got {value!r}")
    if isinstance(value, Iterable):
        items = list(value)
        try:
            seeds = [non_negative_int("seed", s) for s in items]
        except ValueError:
            raise ValueError(f"{_SEEDS_GRAMMAR}, got {items!r}") from None
        if not seeds:
            raise ValueError(f"{_SEEDS_GRAMMAR}, got an empty list")
        return _distinct(seeds, items)
    try:
        return tuple(range(non_negative_int("seeds", value)))
    except ValueError:
        raise ValueError(f"{_SEEDS_GRAMMAR}, got {value!r}") from None


def seeds_text(seeds: tuple[int, ...]) -> str:
    """``"0..19"`` for a run of consecutive seeds, else ``"3, 5, 9"``; ``""`` for none."""
    if seeds and list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 2:
        return f"{seeds[0]}..{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)
