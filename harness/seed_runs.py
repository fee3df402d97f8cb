"""Several training seeds of one agent on the same starts: per seed, over the seeds, and rliable's aggregates.

A trained agent is a training recipe, and a recipe is judged over several training seeds, each
scored on the same held-out starts as its references (the MPCs, deterministic: one run each).
The inputs here are episode costs keyed by run and path, in the same start order for every
run and the reference::

    runs = {"seed 0": {"eight": [c_0, ..., c_49], "random": [...]}, "seed 1": {...}}
    reference = {"eight": [...], "random": [...]}  # MPC15's on the same starts

Three views, each with one source of truth elsewhere:

- :func:`per_seed`: each run's mean cost per path and its paired difference from the
  reference on the same starts (:func:`harness.robustness.paired_difference`, Student's t);
- :func:`spread`: a per-seed number's mean, sample std, minimum and maximum over the seeds,
  the seed-to-seed spread a single training hides;
- :func:`rliable_table`: the IQM, median and mean of the per-episode cost ratio to a reference
  over all runs and episodes, with rliable's stratified-bootstrap 95 % intervals
  (:func:`harness.statistics.interval_estimates`; the starts are the strata, the runs are
  resampled within each), and :func:`ratio_matrices` for the performance profiles.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from harness.robustness import paired_difference

__all__ = ["held_out", "per_seed", "ratio_matrices", "rliable_table", "spread"]

Costs = Mapping[str, Sequence[float]]


def held_out(costs: Costs) -> dict[str, Any]:
    """``{"held_out": {path: {"cost": [...]}}}``: a run's costs in the layout :mod:`harness.statistics` reads."""
    return {"held_out": {path: {"cost": [float(c) for c in values]} for path, values in costs.items()}}


def _check_paths(name: str, costs: Costs, reference: Costs, paths: Sequence[str]) -> None:
    for path in paths:
        if path not in costs or path not in reference:
            raise ValueError(f"{name}: path {path!r} missing from the run or from the reference")
        if len(costs[path]) != len(reference[path]):
            raise ValueError(
                f"{name}: path {path!r} has {len(costs[path])} episodes, the reference {len(reference[path])}"
            )


def per_seed(runs: Mapping[str, Costs], reference: Costs, paths: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Each run's mean episode cost per path and its paired difference from ``reference``.

    Args:
        runs: run label -> path -> episode costs (the module docstring).
        reference: path -> the reference's costs on the same starts.
        paths: the paths to report.

    Returns:
        ``out[run][path]``: ``{"mean": mean cost, "ratio": mean cost / the reference's mean,
        "paired": paired_difference(costs, reference)}``.

    Raises:
        ValueError: no run, a path missing, or a run with another number of episodes than the reference.
    """
    if not runs:
        raise ValueError("per_seed needs at least one run")
    out: dict[str, dict[str, Any]] = {}
    for name, costs in runs.items():
        _check_paths(name, costs, reference, paths)
        out[name] = {}
        for path in paths:
            paired = paired_difference(costs[path], reference[path])
            mean = float(np.mean(costs[path]))
            out[name][path] = {"mean": mean, "ratio": mean / paired["reference_mean"], "paired": paired}
    return out


def spread(values: Sequence[float]) -> dict[str, float | int]:
    """Mean, sample std (0 for one value), minimum and maximum of one number over the seeds.

    Raises:
        ValueError: no value.
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1 or arr.size == 0:
        raise ValueError(f"spread needs a non-empty list of numbers, got shape {arr.shape}")
    return {
        "n": int(arr.size),
        "mean": float(arr.mean()),
        "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
        "min": float(arr.min()),
        "max": float(arr.max()),
    }


def ratio_matrices(
    algorithms: Mapping[str, Sequence[Costs]], reference: Costs, paths: Sequence[str]
) -> dict[str, np.ndarray]:
    """Per algorithm the (runs x episodes) matrix of episode cost / the reference's on the same start.

    Args:
        algorithms: name -> one :data:`Costs` per run (a deterministic agent: one run).
        reference: the reference's costs (the denominator).
        paths: the paths, concatenated in this order along the episodes.

    Raises:
        ValueError: as :func:`harness.statistics.score_matrix` (a path missing, runs of unequal length).
    """
    from harness.statistics import score_matrix

    return {
        name: score_matrix([held_out(run) for run in runs], held_out(reference), paths)
        for name, runs in algorithms.items()
    }


def rliable_table(
    algorithms: Mapping[str, Sequence[Costs]],
    reference: Costs,
    paths: Sequence[str],
    reps: int = 2000,
    seed: int = 0,
) -> dict[str, dict[str, Any]]:
    """The IQM, median and mean of the cost ratio to ``reference``, with rliable's stratified-bootstrap 95 % CIs.

    Args:
        algorithms: name -> one :data:`Costs` per run.
        reference: the denominator's costs on the same starts.
        paths: the paths.
        reps: bootstrap replications.
        seed: the bootstrap's seed.

    Returns:
        ``out[name]``: ``{"runs", "episodes"}`` (the matrix's shape) and, per aggregate of
        :data:`harness.statistics.AGGREGATES`, ``{"point": x, "ci95": [low, high]}``; a
        single run has a zero-width interval (nothing to resample within a start).
    """
    from harness.statistics import AGGREGATES, interval_estimates

    matrices = ratio_matrices(algorithms, reference, paths)
    points, intervals = interval_estimates(matrices, reps=reps, seed=seed)
    out: dict[str, dict[str, Any]] = {}
    for name, matrix in matrices.items():
        row: dict[str, Any] = {"runs": int(matrix.shape[0]), "episodes": int(matrix.shape[1])}
        for i, aggregate in enumerate(AGGREGATES):
            row[aggregate] = {
                "point": float(points[name][i]),
                "ci95": [float(intervals[name][0, i]), float(intervals[name][1, i])],
            }
        out[name] = row
    return out
