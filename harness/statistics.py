"""Aggregate statistics over seeds and episodes with rliable: IQM, stratified-bootstrap CIs, profiles.

The score of one episode is its **normalised cost**: the episode's cost (the paper's quadratic
cost) divided by MPC15's cost on the same start (the same path and reset seed), so 1.0 is
MPC15 and **lower is better**.  A run (one training seed) gives one score per held-out start;
``score_matrix`` stacks the runs of one algorithm into a (seeds x episodes) matrix, rliable's
(``num_runs`` x ``num_tasks``) layout, each start a task.

Orientation for rliable, which is written for scores where higher is better:

- The aggregates (:data:`AGGREGATES`: the IQM, the median, the mean) are given the cost ratios
  as they are: each commutes with negation (the IQM of -x is minus the IQM of x), so the point
  estimate and the bootstrap interval are those of the cost ratio, and lower is better.
- The performance profile is the fraction of episodes whose cost ratio is **at most** tau
  (:func:`profile`, passed to rliable as the function it bootstraps), not rliable's default
  fraction above tau: the curve of a better algorithm is higher and further left.

The intervals are rliable's stratified bootstrap (``rliable.library.get_interval_estimates``,
percentile method): the runs are resampled with replacement within each start, so a
confidence interval expresses the spread over training seeds; with a single seed it has zero
width (nothing to resample), and ``benchmarks/rliable_report.py`` prints the number of seeds
and episodes under its table for that reason.

rliable is the ``stats`` extra (``pip install -e .[stats]``); it is imported inside the
functions that need it.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harness.baselines import HELD_OUT_PATHS

__all__ = [
    "AGGREGATES",
    "CONFIDENCE",
    "aggregate",
    "interval_estimates",
    "normalised_scores",
    "plot_profiles",
    "profile",
    "profiles",
    "score_matrix",
]

#: The 95 % intervals of the brief's protocol.
CONFIDENCE = 0.95


def _iqm(scores: np.ndarray) -> float:
    from rliable import metrics  # rliable: the stats extra

    return float(metrics.aggregate_iqm(scores))


def _median(scores: np.ndarray) -> float:
    from rliable import metrics  # rliable: the stats extra

    return float(metrics.aggregate_median(scores))


def _mean(scores: np.ndarray) -> float:
    from rliable import metrics  # rliable: the stats extra

    return float(metrics.aggregate_mean(scores))


#: The aggregates of the normalised costs, in the table's order, as rliable defines them: the
#: IQM (the mean of all runs' and episodes' scores without the lowest and the highest 25 %),
#: the median of each start's mean over the runs, and the mean.
AGGREGATES: dict[str, Callable[[np.ndarray], float]] = {"IQM": _iqm, "median": _median, "mean": _mean}


def normalised_scores(
    result: Mapping[str, Any], reference: Mapping[str, Any], paths: Sequence[str] = HELD_OUT_PATHS
) -> np.ndarray:
    """One run's normalised costs: each held-out episode's cost over MPC15's on the same start.

    Args:
        result: One run's evaluation, as ``harness.baselines.evaluate_controller`` returns it
            (``{"held_out": {path: {"cost": [...]}}}``, costs in seed order).
        reference: MPC15's (``harness.baselines.cached_mpc_reference``), the same layout.
        paths: The paths, in the order of the returned scores.

    Returns:
        The ratios (dimensionless, lower is better), path after path, each in seed order.

    Raises:
        ValueError: A path missing from either, a start MPC15 was not run on, or an MPC cost
            that is not positive.
    """
    out: list[np.ndarray] = []
    for path in paths:
        try:
            costs = np.asarray(result["held_out"][path]["cost"], dtype=float)
            ref = np.asarray(reference["held_out"][path]["cost"], dtype=float)
        except (KeyError, TypeError):
            raise ValueError(f"held-out path {path!r} missing from a result or from the MPC15 reference") from None
        if len(costs) > len(ref):
            raise ValueError(f"path {path!r}: {len(costs)} episodes but MPC15 ran only {len(ref)} starts")
        if np.any(ref[: len(costs)] <= 0.0):
            raise ValueError(f"path {path!r}: MPC15's costs must be positive to normalise by them")
        out.append(costs / ref[: len(costs)])
    return np.concatenate(out) if out else np.zeros(0)


def score_matrix(
    results: Sequence[Mapping[str, Any]], reference: Mapping[str, Any], paths: Sequence[str] = HELD_OUT_PATHS
) -> np.ndarray:
    """The (runs x episodes) matrix of normalised costs of several runs (seeds) of one algorithm.

    Args:
        results: One evaluation per run (:func:`normalised_scores`), each on the same starts.
        reference: MPC15's evaluation.
        paths: The held-out paths.

    Returns:
        ``scores[n, m]``: run n's normalised cost on start m.

    Raises:
        ValueError: No run, or runs evaluated on different numbers of starts.
    """
    if not results:
        raise ValueError("score_matrix needs at least one run")
    rows = [normalised_scores(r, reference, paths) for r in results]
    if len({len(r) for r in rows}) != 1:
        raise ValueError(f"the runs were evaluated on different numbers of starts: {[len(r) for r in rows]}")
    return np.stack(rows)


def aggregate(scores: np.ndarray) -> np.ndarray:
    """The :data:`AGGREGATES` of a (runs x episodes) matrix, in their order (rliable's point estimates)."""
    return np.array([f(scores) for f in AGGREGATES.values()])


def _bootstrap(
    score_dict: Mapping[str, np.ndarray], func: Callable[[np.ndarray], np.ndarray], reps: int, seed: int
) -> Any:
    """Run rliable's ``get_interval_estimates``: stratified bootstrap, percentile 95 % intervals, seeded."""
    from rliable import library  # rliable: the stats extra

    # rliable 1.2's StratifiedBootstrap draws its resamples from NumPy's global generator (the
    # random_state it passes to arch is not used for them): seed that for the call, then put
    # the caller's state back.
    state = np.random.get_state()  # noqa: NPY002 (rliable draws from the legacy global generator)
    np.random.seed(seed)  # noqa: NPY002
    try:
        with warnings.catch_warnings():  # arch's notice that its random_state argument will go
            warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)
            return library.get_interval_estimates(
                dict(score_dict),
                func,
                reps=int(reps),
                confidence_interval_size=CONFIDENCE,
                random_state=np.random.RandomState(seed),
            )
    finally:
        np.random.set_state(state)  # noqa: NPY002


def interval_estimates(
    score_dict: Mapping[str, np.ndarray], reps: int = 2000, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Point estimates and stratified-bootstrap 95 % CIs of :data:`AGGREGATES`, per algorithm.

    Args:
        score_dict: Algorithm -> (runs x episodes) normalised costs (:func:`score_matrix`).
        reps: Bootstrap replications.
        seed: The bootstrap's random seed (the intervals are reproducible).

    Returns:
        ``(points, intervals)``: ``points[algo]`` the aggregates (shape ``(len(AGGREGATES),)``),
        ``intervals[algo]`` their lower and upper bounds (shape ``(2, len(AGGREGATES))``).
    """
    return _bootstrap(score_dict, aggregate, reps, seed)


def profile(scores: np.ndarray, taus: Sequence[float]) -> np.ndarray:
    """The performance profile of lower-is-better scores: the fraction of all scores <= each tau."""
    flat = np.asarray(scores, dtype=float).ravel()
    return np.array([np.mean(flat <= tau) for tau in taus])


def profiles(
    score_dict: Mapping[str, np.ndarray], taus: Sequence[float], reps: int = 2000, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Each algorithm's :func:`profile` at ``taus``, with its stratified-bootstrap 95 % band.

    Args:
        score_dict: Algorithm -> (runs x episodes) normalised costs.
        taus: The thresholds (cost ratios to MPC15).
        reps: Bootstrap replications.
        seed: The bootstrap's random seed.

    Returns:
        ``(curves, bands)``: ``curves[algo]`` of shape ``(len(taus),)``, ``bands[algo]`` of
        shape ``(2, len(taus))`` (lower, upper).
    """
    taus = list(taus)
    return _bootstrap(score_dict, lambda scores: profile(scores, taus), reps, seed)


def plot_profiles(
    curves: Mapping[str, np.ndarray],
    bands: Mapping[str, np.ndarray],
    taus: Sequence[float],
    path: str | os.PathLike[str],
    reference: str = "MPC15",
) -> Path:
    """Draw the performance profiles (rliable's ``plot_utils.plot_performance_profiles``) to a PNG.

    Args:
        curves: From :func:`profiles`.
        bands: From :func:`profiles`.
        taus: Their thresholds.
        path: The image file to write (its folder is created).
        reference: The agent the costs are divided by, for the axis label.

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from rliable import plot_utils  # rliable: the stats extra

    path = Path(path)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    plot_utils.plot_performance_profiles(
        dict(curves),
        np.asarray(taus, dtype=float),
        performance_profile_cis=dict(bands),
        ax=ax,
        xlabel=f"episode cost / {reference}'s on the same start " + r"($\tau$)",
        ylabel=r"fraction of episodes with ratio $\leq \tau$",
        labelsize="large",
        ticklabelsize="medium",
    )
    ax.axvline(1.0, color="0.5", linewidth=0.8, linestyle="--")
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small", frameon=False)  # beside the curves
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
