"""The baselines' held-out results as the field reports them: IQM and 95 % CIs over seeds (rliable).

    python benchmarks/rliable_report.py                                # runs/baselines/results.json
    python benchmarks/rliable_report.py --results R.json --mpc M.json --figure profiles.png --algos ppo,sac
    python benchmarks/rliable_report.py --results A/results.json B/results.json   # two streams' runs

Reads one or more results files of ``benchmarks/baselines.py`` (merged as
:func:`harness.baselines.merge_results` merges them) (a list of runs: ``algo``, ``seed``,
``steps``, ``recipe``, and the evaluations: the raw network's, ``raw`` for a run rated behind
the guard and ``final`` otherwise, and ``guarded``, behind the wheel-limit guard) and MPC15's
costs on the same starts (``mpc15.json`` beside it).  Each
held-out episode's cost is divided by MPC15's on the same start (1.0 is MPC15, lower is
better); the runs of one algorithm (same ``algo``, budget and recipe digest) are its seeds.
Prints a Markdown table, one line per algorithm and evaluation: the IQM, median and mean of the
normalised costs over all seeds and episodes, each with its stratified-bootstrap 95 % CI
(``harness.statistics``), then the number of seeds and episodes; writes the performance
profiles (the fraction of episodes at most tau x MPC15's cost) to ``--figure``.
Constant u_ref (one deterministic run, from the MPC15 file) is the reference row, once per
evaluation: ``raw`` as it acts, ``guarded`` behind the guard (``constant_guarded``, when the file
has it).

Exit status: 0 done; 2 a missing or malformed file, or a bad option, before any work.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.cli import Parser, positive_int  # noqa: E402  this checkout's harness

#: The evaluations of a run that can be reported: the raw network, behind the wheel-limit guard.
RECORDS = ("raw", "guarded")
#: Constant u_ref's evaluation in MPC15's file for each of :data:`RECORDS`.
CONSTANT = {"raw": "constant", "guarded": "constant_guarded"}


def evaluation(row: Mapping[str, Any], record: str) -> Mapping[str, Any] | None:
    """A run's evaluation ``record``: ``raw`` is the row's ``raw`` (a run rated behind its guard) or ``final``."""
    if record == "raw":
        return row.get("raw", row.get("final"))
    return row.get(record)


def groups(rows: Sequence[Mapping[str, Any]], records: Sequence[str]) -> dict[str, list[Mapping[str, Any]]]:
    """The runs' evaluations grouped into algorithms: label -> one evaluation per seed.

    Runs with the same ``algo``, ``steps`` and ``recipe`` are the seeds of one algorithm (a
    seed run twice counts once, the later run); an ``algo`` with several budgets or recipes
    gets them in its label.

    Raises:
        ValueError: A run without ``algo``, ``seed`` or a requested evaluation.
    """
    runs: dict[tuple[str, Any, Any], dict[Any, Mapping[str, Any]]] = {}
    for row in rows:
        if not isinstance(row, Mapping) or "algo" not in row or "seed" not in row:
            raise ValueError(f"a run without 'algo' and 'seed': {str(row)[:80]}")
        runs.setdefault((row["algo"], row.get("steps"), row.get("recipe")), {})[row["seed"]] = row
    per_algo: dict[str, int] = {}
    for algo, _, _ in runs:
        per_algo[algo] = per_algo.get(algo, 0) + 1
    out: dict[str, list[Mapping[str, Any]]] = {}
    for (algo, steps, digest), seeds in runs.items():
        name = algo if per_algo[algo] == 1 else f"{algo} ({steps} steps, recipe {str(digest)[:6]})"
        for record in records:
            found = {seed: evaluation(row, record) for seed, row in seeds.items()}
            missing = [seed for seed, result in found.items() if result is None]
            if missing:
                raise ValueError(f"{name}: seeds {missing} have no {record!r} evaluation")
            out[f"{name}, {record}"] = [result for _, result in sorted(found.items()) if result is not None]
    return out


def _interval(point: float, low: float, high: float) -> str:
    return f"{point:.3f} [{low:.3f}, {high:.3f}]"


def report(
    rows: Sequence[Mapping[str, Any]],
    reference: Mapping[str, Any],
    records: Sequence[str] = tuple(RECORDS),
    reps: int = 2000,
    figure: Path | None = None,
) -> str:
    """The Markdown table (and the note under it) of ``rows``; draws the profiles to ``figure``."""
    import numpy as np

    from harness.baselines import HELD_OUT_PATHS, HELD_OUT_SEEDS, ended_early
    from harness.statistics import AGGREGATES, interval_estimates, plot_profiles, profiles, score_matrix

    evaluations = groups(rows, records)
    for record in records:
        key = CONSTANT[record]
        if key in reference:
            evaluations[f"constant u_ref, {record}"] = [reference[key]]
    scores = {name: score_matrix(results, reference) for name, results in evaluations.items()}
    points, intervals = interval_estimates(scores, reps=reps)
    names = list(AGGREGATES)
    lines = [
        "| algorithm, evaluation | "
        + " | ".join(f"{n} [95 % CI]" for n in names)
        + " | seeds | episodes | ended early |",
        "|---|" + "---|" * (len(names) + 3),
    ]
    for name, matrix in scores.items():
        cells = [_interval(points[name][i], *intervals[name][:, i]) for i in range(len(names))]
        early = sum(ended_early({"held_out": r["held_out"]}) for r in evaluations[name])
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {matrix.shape[0]} | {matrix.size} | {early} |")
    algorithms = {name.rsplit(", ", 1)[0]: matrix.shape[0] for name, matrix in scores.items()}
    seeds = ", ".join(f"{name} {n}" for name, n in algorithms.items())
    per_seed = {matrix.shape[1] for matrix in scores.values()}
    lines += [
        "",
        f"Seeds: {seeds}. Episodes per seed: {', '.join(map(str, sorted(per_seed)))} (reset seeds "
        f"{HELD_OUT_SEEDS[0]}..{HELD_OUT_SEEDS[-1]} on {', '.join(HELD_OUT_PATHS)}; 1200 steps).",
        "Score: episode cost / MPC15's cost on the same start (lower is better; 1 = MPC15). "
        f"Stratified bootstrap over seeds within each start, {reps} replications, percentile 95 % CIs "
        "(rliable); one seed gives a zero-width interval. An episode that ended early stopped "
        "accumulating cost.",
    ]
    if figure is not None:
        ratios = np.concatenate([m.ravel() for m in scores.values()])
        taus = np.linspace(min(0.9, float(ratios.min())), min(2.0, max(1.2, float(np.quantile(ratios, 0.98)))), 81)
        curves, bands = profiles(scores, taus, reps=reps)
        lines.append(f"Performance profiles: {plot_profiles(curves, bands, taus, figure)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--results",
        type=Path,
        nargs="+",
        default=[ROOT / "runs" / "baselines" / "results.json"],
        metavar="FILE",
        help="results files of benchmarks/baselines.py, merged (a run in a later file replaces the same run)",
    )
    parser.add_argument(
        "--mpc", type=Path, default=None, help="MPC15's costs (default: mpc15.json beside the first --results)"
    )
    parser.add_argument(
        "--records",
        default=",".join(RECORDS),
        help=f"the evaluations to report, comma-separated: {', '.join(RECORDS)} (the network, behind the guard)",
    )
    parser.add_argument("--algos", default="", help="only these algorithms (the runs' algo), comma-separated")
    parser.add_argument("--reps", type=positive_int, default=2000, help="bootstrap replications")
    parser.add_argument(
        "--select",
        choices=["last", "validation"],
        default="last",
        help="the model rated per run: the one the results file rates, or its choice on the validation starts "
        "(benchmarks/baselines.py --select validation; runs not validated are left out)",
    )
    parser.add_argument(
        "--figure", type=Path, default=None, help="the performance profiles' PNG (default: beside the first --results)"
    )
    args = parser.parse_args(argv)
    records = [r.strip() for r in args.records.split(",") if r.strip()]
    bad = [r for r in records if r not in RECORDS]
    if bad or not records:
        parser.error(f"--records {args.records!r}; valid choices: {', '.join(RECORDS)}")
    if args.reps < 1:
        parser.error(f"--reps must be a positive integer, got {args.reps}")
    from harness.baselines import merge_results, validated_rows

    first = args.results[0]
    mpc = args.mpc if args.mpc is not None else first.with_name("mpc15.json")
    try:
        rows = merge_results(args.results)
    except ValueError as error:
        parser.error(f"--results: {error}")
    if args.select == "validation":
        rows = validated_rows(rows)
    try:
        reference = json.loads(mpc.read_text())
    except (OSError, ValueError) as error:
        parser.error(f"--mpc {mpc}: {error}")
    if not isinstance(reference, dict) or "held_out" not in reference:
        parser.error("--mpc must hold MPC15's held-out costs (benchmarks/baselines.py's mpc15.json)")
    algos = [a.strip() for a in args.algos.split(",") if a.strip()]
    if algos:
        present = sorted({str(row.get("algo")) for row in rows if isinstance(row, dict)})
        unknown = [a for a in algos if a not in present]
        if unknown:
            files = " ".join(map(str, args.results))
            parser.error(f"--algos {','.join(unknown)}: not in {files}; valid choices: {', '.join(present)}")
        rows = [row for row in rows if row.get("algo") in algos]
    figure = args.figure if args.figure is not None else first.with_name("rliable_profiles.png")
    try:
        text = report(rows, reference, records, args.reps, figure)
    except ValueError as error:
        parser.error(str(error))
    print(text)
    return 0


if __name__ == "__main__":
    from harness.signals import run_cli

    run_cli("rliable_report", main)
