"""Training seeds of a policy against the MPCs on a perturbed robot, on held-out starts, ranked two ways.

    python benchmarks/robust_policy.py [--model ZIP [--model ZIP ...]] [--perturbation realistic]
        [--paths eight,random] [--seeds 50] [--workers 2] [--paper] [--robust] [--oracle] [--baselines]
        [--raw] [--guard MARGIN[,MARGIN...]] [--cache FILE] [--json FILE]
        [--rliable] [--reps 2000] [--figure PNG]

Every episode: ``reset(seed=i)`` for i in 0 .. seeds - 1 (training draws from 100000 up),
clip saturation, 1200 steps, through :func:`omr_gym.rollout.rollout`, scored on the true
state (:mod:`omr_gym.metrics`): the episode cost (minus the sum of the rewards, from the true
errors), the *violations* (steps with a commanded wheel over the TRUE wheel limit), the limit
excess (the episode integral of the peak commanded wheel speed's excess over that limit,
m/s x s), the steps at which the wheel-limit guard would have lowered u_R (a commanded wheel
over the limit the controller knows, the nominal q_max: :class:`harness.grid.GuardWatch`) and
whether the episode left the path.

Each ``--model`` zip is one training seed of one agent (its label: the seed in the zip's
``omr_gym.json``); every seed runs on the same starts.  Per seed, the policy runs as shipped
(its zip's guard: the wheel-limit guard of the nominal robot, :func:`omr_gym.guard.guard_speed`),
``--raw`` adds the network without any guard, ``--guard`` adds the shipped policy behind
:class:`omr_gym.guard.PlantGuardedAgent` (the perturbed robot's guard) with each margin.
The references are deterministic, one run each, from the catalogue (:mod:`harness.catalogue`,
as ``evaluate.py`` builds them): MPC15 (nominal model), ``--robust`` MPC15-robust,
``--oracle`` MPC15-oracle, ``--guard-mpcs`` those two behind the wheel-limit guard too,
``--baselines`` FS and VC (constant u_ref, clip) with VC behind the wheel-limit guard.
``--cache`` keeps every episode between runs (a policy's keyed by its file's digest), so a new
seed or a new report costs only what has not run.

The report (Markdown on stdout; ``--json`` writes its numbers, ``--cache`` every episode):

- per path, two rankings (:mod:`harness.ranking`): **within the limit** (an agent that
  commanded a wheel over the limit it knows on any start is scored behind a guard and says so:
  the policy behind its nominal guard and behind each plant guard, VC behind the wheel-limit
  guard; the others as they act) and **raw** (every agent as it acts, the policy without its
  guard); per agent the mean cost (a seeded agent: the mean ± sample std over its seeds of the
  per-seed means), the paired difference from MPC15 in % (per seed, 95 % t interval,
  :func:`harness.robustness.paired_difference`), the ratio to the oracle, the violations, the
  limit excess, the steps over the known limit and the episodes that ended early;
- per seed of the policy, the same numbers, with the ratio to the oracle's mean cost and the
  paired 95 % t interval of the difference from the oracle on the same starts, as a ratio;
- ``--rliable``: the IQM, median and mean of the per-episode cost ratio to MPC15-oracle (with
  ``--oracle``) and to MPC15 over all seeds and held-out episodes, with stratified-bootstrap
  95 % CIs (:func:`harness.seed_runs.rliable_table`); ``--figure`` draws the performance
  profiles of the ratio to the oracle (or to MPC15 without it).

``--paper`` adds the paper scenario (``reset(seed=0, options={"scenario": "paper"})``: the
paper's start, the plant drawn from seed 0); it is reported per path, never pooled.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import multiprocessing as mp
import os
import platform
import signal
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.cli import Parser, non_negative_float, positive_int  # noqa: E402  this checkout's harness
from harness.signals import die_with_parent, run_cli  # noqa: E402

STEPS = 1200
#: The deterministic references: key -> (catalogue name, behind the wheel-limit guard).
REFERENCES: dict[str, tuple[str, bool]] = {
    "mpc15": ("MPC15", False),
    "mpc15-oracle": ("MPC15-oracle", False),
    "mpc15-robust": ("MPC15-robust", False),
    "fs": ("FS", False),
    "vc": ("VC", False),
    "vc+guard": ("VC", True),
    "mpc15-oracle+guard": ("MPC15-oracle", True),
    "mpc15-robust+guard": ("MPC15-robust", True),
}
#: How each agent is named in the tables.
LABELS = {
    "mpc15": "MPC15",
    "mpc15-oracle": "MPC15-oracle",
    "mpc15-robust": "MPC15-robust",
    "fs": "FS",
    "vc": "VC",
    "vc+guard": "VC + wheel-limit guard",
    "mpc15-oracle+guard": "MPC15-oracle + wheel-limit guard",
    "mpc15-robust+guard": "MPC15-robust + wheel-limit guard",
    "raw": "{name}, raw (no guard)",
    "shipped": "{name} + nominal guard (as shipped)",
}
#: The agents that run behind a guard (besides the plant guard's ``"plant:<margin>"``).
GUARDED = ("shipped", "vc+guard", "mpc15-oracle+guard", "mpc15-robust+guard")
#: Each agent's run behind a guard, scored within the limit when the agent itself commanded a wheel over q_max.
GUARDED_RUN = {
    "raw": "shipped",
    "vc": "vc+guard",
    "mpc15-oracle": "mpc15-oracle+guard",
    "mpc15-robust": "mpc15-robust+guard",
}
#: The episode record's numbers, per episode.
FIELDS = ("cost", "violations", "limit_excess", "known_limit_steps", "steps")


def _worker_init(parent: int) -> None:
    """A pool worker: one OpenMP thread, set before its first heavy import (never in the caller's process).

    Ctrl-C is the parent's to handle (it ends the pool), and the worker is killed when the
    parent ``parent`` ends however it ends: a killed parent left its workers waiting forever.
    """
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent, signal.SIGKILL)


def _episode(job: tuple[str, str, str, str, float, int, bool]) -> dict[str, Any]:
    """One episode of ``who`` on ``path`` from ``reset(seed)`` (the module docstring).

    ``who``: a key of :data:`REFERENCES`, ``"raw"`` / ``"shipped"`` (the zip ``model``
    without a guard / with its own) or ``"plant:<margin>"`` (the shipped policy behind
    :class:`omr_gym.guard.PlantGuardedAgent`).  ``paper``: from the paper's start (the plant
    still drawn from ``seed``, so that every agent meets the same robot).
    """
    from harness.grid import GuardWatch
    from omr_gym.guard import GuardedAgent, PlantGuardedAgent
    from omr_gym.rollout import rollout

    who, model, path, perturbation, scale, seed, paper = job
    env_options = {"perturbation": perturbation, "perturbation_scale": scale}
    agent: Any
    if who in REFERENCES:
        from harness.catalogue import agent_spec, make_agent, make_env

        name, guarded = REFERENCES[who]
        spec = agent_spec(name, None, ROOT / "models")
        env = make_env(spec, path, STEPS, **env_options)
        agent = make_agent(spec, env)
        if guarded:
            agent = GuardedAgent(agent)
    else:
        agent = _policy(model, who != "raw")
        env = agent.make_env(path=path, max_episode_steps=STEPS, **env_options)
        agent.check_env(env)
        if who.startswith("plant:"):
            agent = PlantGuardedAgent(agent, env.unwrapped.config, float(who.split(":", 1)[1]))  # type: ignore[attr-defined]
    watch = GuardWatch(agent)
    try:
        episode = rollout(env, watch, seed=seed, options={"scenario": "paper"} if paper else None, max_steps=STEPS)
    finally:
        env.close()
    m = episode.metrics
    return {
        "cost": float(m.episode_cost),
        "violations": int(m.saturated_steps),
        "limit_excess": float(m.limit_excess),
        "known_limit_steps": int(watch.guard_steps),
        "steps": int(m.steps),
        "end_reason": episode.end_reason,
    }


@functools.lru_cache(maxsize=8)
def _policy(model: str, guard: bool) -> Any:
    """The zip's :class:`agents.policy.PolicyAgent`, loaded once per worker (``rollout`` resets it per episode)."""
    from agents.policy import PolicyAgent

    return PolicyAgent.load(model, guard=guard)


def _margins(text: str) -> list[float]:
    """``--guard``'s comma-separated margins, each in [0, 1)."""
    try:
        margins = [float(m) for m in text.split(",") if m.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--guard takes margins like 0,0.02, got {text!r}") from None
    if not margins or any(not 0.0 <= m < 1.0 for m in margins):
        raise argparse.ArgumentTypeError(f"--guard margins must lie in [0, 1), got {text!r}")
    return margins


def _digest(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


def _seed_label(path: str) -> str:
    """``"seed N"`` from the zip's training arguments, else the file's stem."""
    from agents.model_files import read_metadata

    seed = read_metadata(path).get("args", {}).get("seed")
    return f"seed {seed}" if seed is not None else Path(path).stem


def _label(who: str, name: str) -> str:
    if who.startswith("plant:"):
        return f"{name} + PlantGuard, margin {who.split(':', 1)[1]}"
    return LABELS[who].format(name=name)


# --------------------------------------------------------------------------- the report
def _mean(records: Sequence[Mapping[str, Any]], field: str) -> float:
    return float(sum(r[field] for r in records) / len(records))


def _cell(runs: Mapping[str, list[dict[str, Any]]], reference: list[float], oracle: list[float] | None) -> dict:
    """One agent on one path: per run (seed) and over the runs."""
    from harness.seed_runs import per_seed, spread

    costs = {run: {"p": [r["cost"] for r in recs]} for run, recs in runs.items()}
    paired = per_seed(costs, {"p": reference}, ["p"])
    to_oracle = per_seed(costs, {"p": oracle}, ["p"]) if oracle is not None else None
    per_run: dict[str, Any] = {}
    for run, recs in runs.items():
        entry: dict[str, Any] = {f: _mean(recs, f) for f in FIELDS}
        entry["ended_early"] = sum(1 for r in recs if r["end_reason"])
        entry["episodes"] = len(recs)
        entry["vs_mpc15"] = paired[run]["p"]["paired"]
        entry["ratio_mpc15"] = paired[run]["p"]["ratio"]
        entry["ratio_oracle"] = to_oracle[run]["p"]["ratio"] if to_oracle is not None else None
        entry["vs_oracle"] = to_oracle[run]["p"]["paired"] if to_oracle is not None else None
        per_run[run] = entry
    over = {f: spread([e[f] for e in per_run.values()]) for f in (*FIELDS, "ratio_mpc15")}
    over["relative_percent"] = spread([e["vs_mpc15"]["relative_percent"] or 0.0 for e in per_run.values()])
    if oracle is not None:
        over["ratio_oracle"] = spread([e["ratio_oracle"] for e in per_run.values()])
    over["ended_early"] = sum(e["ended_early"] for e in per_run.values())
    cell: dict[str, Any] = {"runs": per_run, "over_runs": over}
    if len(runs) > 1:  # the recipe over its seeds: each start's mean cost over the runs, paired
        from harness.robustness import paired_difference

        pooled = [float(sum(c)) / len(runs) for c in zip(*(v["p"] for v in costs.values()), strict=True)]
        cell["pooled"] = {
            "cost": float(sum(pooled)) / len(pooled),
            "vs_mpc15": paired_difference(pooled, reference),
            "vs_oracle": None if oracle is None else paired_difference(pooled, oracle),
        }
    return cell


def _value(over: Mapping[str, Any], field: str, fmt: str) -> str:
    s = over[field]
    text = format(s["mean"], fmt)
    return text if s["n"] == 1 else f"{text} ± {format(s['std'], fmt)}"


def _relative(cell: Mapping[str, Any], is_reference: bool) -> str:
    if is_reference:
        return "0"
    runs = list(cell["runs"].values())
    if len(runs) == 1:
        p = runs[0]["vs_mpc15"]
        ci = p["relative_ci95"]
        return f"{p['relative_percent']:+.1f}" + (f" [{ci[0]:+.1f}, {ci[1]:+.1f}]" if ci else "")
    s = cell["over_runs"]["relative_percent"]
    return f"{s['mean']:+.1f} ± {s['std']:.1f} ({s['min']:+.1f} to {s['max']:+.1f})"


def _table(label: str, cells: Mapping[str, dict], ranking: Sequence[Any], oracle: bool) -> list[str]:
    head = "| Rank | Agent | Runs | Episode cost | Δ cost vs MPC15 % | " + ("x oracle | " if oracle else "")
    head += "Violations (true limit) | Limit excess (m/s·s) | Steps over q_max | Ended early |"
    lines = [head, "|---:|---|---:|---:|---:|" + ("---:|" if oracle else "") + "---:|---:|---:|---:|"]
    for k, standing in enumerate(ranking, start=1):
        cell = cells[standing.name]
        over = cell["over_runs"]
        row = f"| {k} | {standing.label} | {over['cost']['n']} | {_value(over, 'cost', '.4f')} | "
        row += f"{_relative(cell, standing.name == 'MPC15')} | "
        if oracle:
            row += f"{_value(over, 'ratio_oracle', '.4f')} | "
        row += (
            f"{_value(over, 'violations', '.1f')} | {_value(over, 'limit_excess', '.4f')} | "
            f"{_value(over, 'known_limit_steps', '.1f')} | {over['ended_early']} |"
        )
        lines.append(row)
    return [f"{label}:", "", *lines, ""]


def report(
    episodes: Mapping[str, Mapping[str, Any]],
    models: Sequence[tuple[str, str]],
    agents: Sequence[str],
    rows: Sequence[tuple[str, list[int]]],
    key: Any,
    name: str,
) -> tuple[list[str], dict[str, Any]]:
    """The ranked tables per path and the per-seed tables (Markdown lines) and their numbers."""
    from harness.ranking import RAW_NOTE, Standing, rank

    md: list[str] = []
    summary: dict[str, Any] = {}
    seeded = [w for w in agents if w not in REFERENCES]
    oracle = "mpc15-oracle" in agents
    for path, seeds in rows:
        reference = [episodes[key("mpc15", "", path, s)]["cost"] for s in seeds]
        oracle_costs = [episodes[key("mpc15-oracle", "", path, s)]["cost"] for s in seeds] if oracle else None
        cells: dict[str, dict] = {}
        for who in agents:
            if who in REFERENCES:
                runs = {"": [episodes[key(who, "", path, s)] for s in seeds]}
            else:
                runs = {label: [episodes[key(who, digest, path, s)] for s in seeds] for label, digest in models}
            cells[_label(who, name)] = {"who": who, **_cell(runs, reference, oracle_costs)}

        def standing(label: str, guarded: bool = False, cells: Mapping[str, dict] = cells) -> Standing:
            over = cells[label]["over_runs"]
            return Standing(label, over["cost"]["mean"], guarded, over["ended_early"])

        # raw: every agent as it acts (the policy without a guard when --raw, else as shipped);
        # within the limit: the guarded runs, and the agents that never commanded a wheel over q_max
        guarded = {label for label, c in cells.items() if c["who"] in GUARDED or c["who"].startswith("plant:")}
        own = "raw" if "raw" in agents else "shipped"
        raw = [standing(label) for label, c in cells.items() if label not in guarded or c["who"] == own]
        broke = {label for label, c in cells.items() if c["over_runs"]["known_limit_steps"]["max"] > 0}
        within = [standing(label, label in guarded) for label in cells if label in guarded or label not in broke]
        title = f"{path}, {len(seeds)} episode{'s' if len(seeds) > 1 else ''}"
        md += [f"### {title}", ""]
        md += _table("Within the wheel limit", cells, rank(within), oracle)
        md += _table("Raw", cells, rank(raw), oracle)
        dropped = sorted(label for label in broke - guarded if GUARDED_RUN.get(cells[label]["who"]) not in agents)
        if dropped:
            md += [f"Not ranked within the limit (a wheel over q_max, no guarded run): {', '.join(dropped)}.", ""]
        md += [RAW_NOTE, ""]
        if seeded:
            md += _per_seed_table(cells, [_label(w, name) for w in seeded], oracle)
        summary[path] = {"seeds": list(seeds), "cells": cells}
    return md, summary


def _per_seed_table(cells: Mapping[str, dict], labels: Sequence[str], oracle: bool) -> list[str]:
    head = "| Agent | Seed | Episode cost | Δ cost vs MPC15 % [95 % CI] | "
    head += "x oracle [95 % CI] | " if oracle else ""
    head += "Violations | Limit excess (m/s·s) | Steps over q_max | Ended early |"
    lines = [
        "Per training seed (and, for several seeds, their per-start mean cost paired with the references):",
        "",
        head,
        "|---|---|---:|---:|" + ("---:|" if oracle else "") + "---:|---:|---:|---:|",
    ]
    for label in labels:
        runs = cells[label]["runs"]
        for run, e in runs.items():
            row = f"| {label} | {run} | {e['cost']:.4f} | {_paired_text(e['vs_mpc15'])} | "
            row += f"{_ratio_text(e['ratio_oracle'], e['vs_oracle'])} | " if oracle else ""
            row += (
                f"{e['violations']:.1f} | {e['limit_excess']:.4f} | {e['known_limit_steps']:.1f} | "
                f"{e['ended_early']}/{e['episodes']} |"
            )
            lines.append(row)
        pooled = cells[label].get("pooled")
        if pooled is not None:
            over = cells[label]["over_runs"]
            row = f"| {label} | {len(runs)} seeds pooled | {pooled['cost']:.4f} | {_paired_text(pooled['vs_mpc15'])} | "
            if oracle:
                vs = pooled["vs_oracle"]
                row += f"{_ratio_text(pooled['cost'] / vs['reference_mean'], vs)} | "
            episodes = sum(e["episodes"] for e in runs.values())
            row += (
                f"{over['violations']['mean']:.1f} | {over['limit_excess']['mean']:.4f} | "
                f"{over['known_limit_steps']['mean']:.1f} | {over['ended_early']}/{episodes} |"
            )
            lines.append(row)
    return [*lines, ""]


def _paired_text(p: Mapping[str, Any]) -> str:
    """A paired difference in % with its 95 % interval."""
    ci = p["relative_ci95"]
    return f"{p['relative_percent']:+.1f}" + (f" [{ci[0]:+.1f}, {ci[1]:+.1f}]" if ci else "")


def _ratio_text(ratio: float, paired: Mapping[str, Any]) -> str:
    """A ratio to the oracle's mean with the paired interval of the difference, as a ratio."""
    ci = paired["relative_ci95"]
    return f"{ratio:.4f}" + (f" [{1 + ci[0] / 100:.4f}, {1 + ci[1] / 100:.4f}]" if ci else "")


def rliable_section(
    episodes: Mapping[str, Mapping[str, Any]],
    models: Sequence[tuple[str, str]],
    agents: Sequence[str],
    paths: Sequence[str],
    seeds: Sequence[int],
    key: Any,
    name: str,
    reps: int,
    figure: Path | None,
) -> tuple[list[str], dict[str, Any]]:
    """rliable's table over the seeds and the held-out episodes of ``paths``, and the profiles' figure."""
    import numpy as np

    from harness.seed_runs import ratio_matrices, rliable_table
    from harness.statistics import AGGREGATES, plot_profiles, profiles

    def costs(who: str, digest: str) -> dict[str, list[float]]:
        return {p: [episodes[key(who, digest, p, s)]["cost"] for s in seeds] for p in paths}

    algorithms: dict[str, list[dict[str, list[float]]]] = {}
    for who in agents:
        runs = [costs(who, "")] if who in REFERENCES else [costs(who, digest) for _, digest in models]
        algorithms[_label(who, name)] = runs
    denominators = [("mpc15-oracle", "MPC15-oracle")] if "mpc15-oracle" in agents else []
    denominators.append(("mpc15", "MPC15"))
    md: list[str] = []
    out: dict[str, Any] = {}
    names = list(AGGREGATES)
    for who, label in denominators:
        table = rliable_table(algorithms, costs(who, ""), paths, reps=reps)
        out[label] = table
        md += [
            f"Episode cost / {label}'s on the same start (lower is better):",
            "",
            "| Agent | " + " | ".join(f"{n} [95 % CI]" for n in names) + " | runs | episodes |",
            "|---|" + "---:|" * (len(names) + 2),
        ]
        for agent, row in table.items():
            cells = [f"{row[n]['point']:.4f} [{row[n]['ci95'][0]:.4f}, {row[n]['ci95'][1]:.4f}]" for n in names]
            md.append(f"| {agent} | " + " | ".join(cells) + f" | {row['runs']} | {row['episodes']} |")
        md.append("")
    md.append(
        f"Runs: {len(models)} training seed{'s' if len(models) != 1 else ''} "
        f"({', '.join(label for label, _ in models)}) of {name}; one run of each "
        f"deterministic agent. Episodes per run: {len(seeds) * len(paths)} (reset seeds {seeds[0]}..{seeds[-1]} on "
        f"{', '.join(paths)}; {STEPS} steps). Stratified bootstrap (rliable): the runs resampled within each start, "
        f"{reps} replications, percentile 95 % CIs; a single run has a zero-width interval."
    )
    if figure is not None:
        who, label = denominators[0]
        matrices = ratio_matrices(algorithms, costs(who, ""), paths)
        ratios = np.concatenate([m.ravel() for m in matrices.values()])
        taus = np.linspace(
            min(0.8, float(ratios.min())), min(1.6, max(1.2, float(np.quantile(ratios, 0.98)))), 81
        ).tolist()
        curves, bands = profiles(matrices, taus, reps=reps)
        md.append(f"Performance profiles: {plot_profiles(curves, bands, taus, figure, reference=label)}")
    return md, out


def main(argv: list[str] | None = None) -> int:
    """Run the comparison and print the Markdown report."""
    parser = Parser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--model", action="append", default=None, help="a policy zip, one training seed; repeat for several"
    )
    parser.add_argument("--name", default="PPO-DR", help="the policy's name in the tables")
    parser.add_argument("--perturbation", default="realistic")
    parser.add_argument("--scale", type=non_negative_float, default=1.0)
    parser.add_argument("--paths", default="eight,random")
    parser.add_argument("--seeds", type=positive_int, default=50)
    parser.add_argument("--workers", type=positive_int, default=2)
    parser.add_argument("--paper", action="store_true", help="also the paper scenario (path eight)")
    parser.add_argument("--robust", action="store_true", help="also MPC15-robust (the design delay and motor lag)")
    parser.add_argument("--oracle", action="store_true", help="also MPC15-oracle (the episode's true plant)")
    parser.add_argument("--baselines", action="store_true", help="also FS and VC (VC behind the guard too)")
    parser.add_argument(
        "--guard-mpcs", action="store_true", help="also the oracle and robust MPCs behind the wheel-limit guard"
    )
    parser.add_argument("--raw", action="store_true", help="also the policy without any guard")
    parser.add_argument(
        "--guard", type=_margins, default=[], help="also the policy behind the plant guard: margins, e.g. 0,0.02"
    )
    parser.add_argument("--no-policy", action="store_true", help="only the references (to fill --cache)")
    parser.add_argument(
        "--no-references", action="store_true", help="only the policy's episodes into --cache, no report"
    )
    parser.add_argument("--cache", type=Path, default=None, help="JSON file keeping every episode between runs")
    parser.add_argument("--json", type=Path, default=None, help="write the report's numbers to this JSON file")
    parser.add_argument("--rliable", action="store_true", help="also rliable's IQM / median / mean with 95 %% CIs")
    parser.add_argument("--reps", type=positive_int, default=2000, help="bootstrap replications (--rliable)")
    parser.add_argument("--figure", type=Path, default=None, help="the performance profiles' PNG (--rliable)")
    args = parser.parse_args(argv)
    if args.seeds < 2:
        parser.error(f"--seeds must be at least 2 (the paired intervals), got {args.seeds}")
    if args.reps < 1:
        parser.error(f"--reps must be a positive integer, got {args.reps}")
    model_paths = args.model or [str(ROOT / "models" / "ppo_dr_omr.zip")]
    missing = [m for m in model_paths if not Path(m).is_file()]
    if missing:
        parser.error(f"--model: no file {missing[0]!r}")
    if args.figure is not None and not args.rliable:
        parser.error("--figure needs --rliable")
    if args.no_references and (args.no_policy or args.cache is None):
        parser.error("--no-references needs --cache and a policy (not --no-policy)")
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    if not paths:
        parser.error("--paths: no path given")

    models = [] if args.no_policy else [(_seed_label(m), _digest(m)) for m in model_paths]
    if len({label for label, _ in models}) != len(models):
        models = [(f"{label} ({digest[:6]})", digest) for label, digest in models]
    files = dict(zip((d for _, d in models), model_paths, strict=False))
    agents = ["mpc15"] + (["mpc15-oracle"] if args.oracle else []) + (["mpc15-robust"] if args.robust else [])
    if args.guard_mpcs:
        agents += [f"{who}+guard" for who in ("mpc15-oracle", "mpc15-robust") if who in agents]
    agents += ["fs", "vc", "vc+guard"] if args.baselines else []
    if models:
        agents += (["raw"] if args.raw else []) + ["shipped"] + [f"plant:{m:g}" for m in args.guard]
    rows: list[tuple[str, list[int]]] = [(p, list(range(args.seeds))) for p in paths]
    if args.paper:
        rows.append(("paper", [0]))  # the paper's start, the plant drawn from seed 0

    def key(who: str, digest: str, label: str, seed: int) -> str:
        return f"{who}|{digest}|{args.perturbation}:{args.scale:g}|{label}|{seed}"

    episodes: dict[str, Any] = {}
    if args.cache is not None and args.cache.is_file():
        episodes = json.loads(args.cache.read_text())
    jobs, keys = [], []
    for label, seeds in rows:
        path = "eight" if label == "paper" else label
        for seed in seeds:
            for who in agents:
                if args.no_references and who in REFERENCES:
                    continue
                digests = [""] if who in REFERENCES else [d for _, d in models]
                for digest in digests:
                    if key(who, digest, label, seed) in episodes:
                        continue
                    jobs.append(
                        (who, files.get(digest, ""), path, args.perturbation, args.scale, seed, label == "paper")
                    )
                    keys.append(key(who, digest, label, seed))
    if jobs:
        with mp.get_context("spawn").Pool(args.workers, initializer=_worker_init, initargs=(os.getpid(),)) as pool:
            for i, result in enumerate(pool.imap(_episode, jobs), start=1):
                episodes[keys[i - 1]] = result
                if args.cache is not None and (i % 20 == 0 or i == len(jobs)):  # kept if the run is stopped
                    args.cache.write_text(json.dumps(episodes, indent=0))
    if args.no_references:
        print(f"{len(jobs)} episodes of {args.name} run into {args.cache}")
        return 0
    print(
        f"{args.name}: {', '.join(f'{lbl} ({f})' for (lbl, _), f in zip(models, model_paths, strict=False))}; "
        f"perturbation {args.perturbation} x {args.scale:g}; {len(jobs)} episodes run, the rest from the cache; "
        f"machine {platform.machine()}, Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}\n"
    )
    md, summary = report(episodes, models, agents, rows, key, args.name)
    print("\n".join(md))
    out: dict[str, Any] = {"perturbation": args.perturbation, "scale": args.scale, "tables": summary}
    if args.rliable:
        seeds = list(range(args.seeds))
        md, out["rliable"] = rliable_section(
            episodes, models, agents, paths, seeds, key, args.name, args.reps, args.figure
        )
        print("\n".join(md))
    if args.json is not None:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    run_cli("robust_policy.py", main)
