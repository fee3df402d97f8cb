"""The robustness evaluation: agents on a perturbed robot, paired with a reference, and a sweep.

Every episode is scored on the true state (:mod:`omr_gym.metrics` reads ``info["truth"]``):
the episode cost, the position MSE, the travel and the *violations*, steps whose commanded
wheel speeds exceeded the TRUE wheel limit.  Two reports (docs/robustness.md,
"Robustness evaluation"):

- the table (:func:`write_table`): per path and perturbation, every agent's mean and sample std over
  the seeds, and a paired comparison of its episode cost with a reference agent (MPC15, the
  MPC with the nominal model: what a user would deploy) on the same robot and the same
  seeds: the mean difference with its 95 % confidence interval (Student's t on the paired
  differences) and the relative difference in %.
- the sweep (:func:`write_sweep`): one preset at scales 0..2; per agent and scale the episode cost
  divided by the reference agent's at the same scale and seed, and the violation rate
  (violations / steps), each as the median and the 25-75 % band over the seeds.

Seeds are held-out ones (training draws seeds from 100000 on): 0..N-1, or any list
(:func:`harness.suites.parse_seeds`).  The grid of (path, perturbation, agent, seed) tasks goes
through :func:`harness.grid.run_grid`: the local process pool, or a Ray cluster with
``ray_address`` (:func:`run_robustness`).

The table ranks the agents of each path and perturbation two ways (:mod:`harness.ranking`):
within the wheel limit (an agent whose commanded wheels broke the limit it knows, on any seed
of the cell, is run again behind the wheel-limit guard and scored so, marked "guarded") and
raw; each with the violations of the TRUE limit and their integral, ``limit_excess``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from harness.catalogue import AgentSpec, UnknownAgentError, agent_spec
from harness.files import OutputDir, json_text, machine_description
from harness.grid import EpisodeResult, Task, breaks_limit, run_episode, run_grid
from harness.ranking import RAW_NOTE, WITHIN_LIMIT_NOTE, Standing, rank
from harness.settings import CLI_PATH_CHOICES, EvalConfig, EvaluationError, check_perturbation, resolve_path
from harness.suites import seeds_text

__all__ = [
    "DEFAULT_SCALES",
    "REPORTED",
    "SWEEP_FIGURE",
    "Condition",
    "RobustnessConfig",
    "RobustnessRun",
    "build_robustness",
    "cell_summary",
    "default_sweep_reference",
    "document_markdown",
    "episode_values",
    "format_sweep",
    "format_table",
    "paired_difference",
    "plot_sweep",
    "run_robustness",
    "sweep_document",
    "sweep_points",
    "table_document",
    "write_sweep",
    "write_table",
]

#: The sweep's default scales: 0 to 2 in 9 steps.
DEFAULT_SCALES = tuple(0.25 * i for i in range(9))
#: The numbers each cell reports (mean and std over seeds), from the metrics or the agent's stats.
REPORTED = (
    "episode_cost",
    "mse_position",
    "travel_distance",
    "saturated_steps",
    "limit_excess",
    "solve_ms_median",
    "solve_ms_p99",
    "failures",
)
#: The table's reference: this agent (the nominal model) on the same perturbed robot and seeds.
TABLE_REFERENCE = "MPC15"
#: The sweep's preferred reference, when the catalogue has it.
ORACLE = "MPC15-oracle"
SWEEP_FIGURE = "figures/robustness_sweep.png"
TABLE_FILES = ("robustness_table.md", "robustness_table.json")
SWEEP_FILES = ("robustness_sweep.md", "robustness_sweep.json")


@dataclass(frozen=True)
class Condition:
    """A perturbation preset at a scale (docs/robustness.md)."""

    preset: str
    scale: float = 1.0

    @property
    def label(self) -> str:
        """``"realistic"``, or ``"harsh x0.5"`` away from scale 1."""
        return self.preset if self.scale == 1.0 else f"{self.preset} x{self.scale:g}"


@dataclass(frozen=True)
class RobustnessConfig:
    """A validated robustness run (:func:`build_robustness`).

    Attributes:
        base: the agents, seeds, episode length, workers and Ray address (its path and
            perturbation are replaced per cell).
        paths: (env path, label) of every path.
        conditions: the perturbations, in order.
        reference: the reference agent, run on the same robot (preset and scale) and seeds.
        sweep: whether this is a sweep over ``conditions``' scales.
    """

    base: EvalConfig
    paths: tuple[tuple[Any, str], ...]
    conditions: tuple[Condition, ...]
    reference: AgentSpec
    sweep: bool = False

    def cell_config(self, path: tuple[Any, str], condition: Condition) -> EvalConfig:
        """The :class:`EvalConfig` of one path under one perturbation."""
        return replace(
            self.base,
            path=path[0],
            path_label=path[1],
            perturbation=condition.preset,
            perturbation_scale=condition.scale,
        )

    @property
    def seeds(self) -> list[int | None]:
        """The reset seeds (None: the paper's start, seeded 0 for the plant)."""
        return list(self.base.seeds) if self.base.seeds else [None]


def _resolve_agent(name: str, base: EvalConfig) -> AgentSpec | None:
    """The spec of ``name`` (case as the catalogue takes it), None when not registered."""
    for spec in base.agents:
        if spec.name.upper() == name.upper():
            return spec
    for candidate in dict.fromkeys((name, name.upper())):
        try:
            return agent_spec(candidate, None, "models")
        except UnknownAgentError:
            continue
    return None


def default_sweep_reference(base: EvalConfig) -> str:
    """``MPC15-oracle`` when the catalogue has it, else ``MPC15``."""
    return ORACLE if _resolve_agent(ORACLE, base) is not None else TABLE_REFERENCE


def _paths(text: str | Sequence[str]) -> tuple[tuple[Any, str], ...]:
    names = text.split(",") if isinstance(text, str) else [p for item in text for p in item.split(",")]
    names = [n.strip() for n in names if n.strip()]
    if not names:
        raise EvaluationError(f"no path given; valid choices: {CLI_PATH_CHOICES}")
    return tuple(resolve_path(n) for n in dict.fromkeys(names))


def build_robustness(
    base: EvalConfig,
    paths: str | Sequence[str],
    presets: str | Sequence[str],
    scale: float = 1.0,
    reference: str | None = None,
    sweep_scales: Sequence[float] | None = None,
) -> RobustnessConfig:
    """Validate the robustness settings on top of ``base`` (:func:`harness.settings.build_config`).

    Args:
        base: the agents, seeds, episode length, workers and Ray address.
        paths: path names or waypoint files (a list, or comma-separated).
        presets: perturbation presets (a list, or comma-separated); the sweep takes one.
        scale: the table's perturbation scale.
        reference: the reference agent's name (None: MPC15 for the table; for the sweep
            :func:`default_sweep_reference`).
        sweep_scales: the sweep's scales (None: no sweep, the table).

    Raises:
        EvaluationError: a bad setting, in one line.
    """
    names = presets.split(",") if isinstance(presets, str) else list(presets)
    names = [n.strip() for n in names if n.strip()]
    if not names:
        raise EvaluationError("no perturbation given; valid choices: nominal, mild, realistic, harsh")
    if sweep_scales is not None:
        if len(names) != 1:
            raise EvaluationError(f"the sweep scales one perturbation preset, got {len(names)}: {','.join(names)}")
        if len(sweep_scales) < 2:
            raise EvaluationError("the sweep needs at least two scales")
        if len(base.seeds) < 2:
            raise EvaluationError("the sweep needs --seeds N with N >= 2 (its bands are over the seeds)")
        conditions = tuple(Condition(*check_perturbation(names[0], k)) for k in dict.fromkeys(sweep_scales))
    else:
        conditions = tuple(dict.fromkeys(Condition(*check_perturbation(n, scale)) for n in names))
    ref_name = reference or (default_sweep_reference(base) if sweep_scales is not None else TABLE_REFERENCE)
    ref = _resolve_agent(ref_name, base)
    if ref is None:
        raise EvaluationError(f"unknown reference agent {ref_name!r}; it must be a catalogue agent (see --agents)")
    if sweep_scales is not None and all(s.name != ref.name for s in base.agents):
        base = replace(base, agents=(*base.agents, ref))  # the ratios need the reference at every scale
    return RobustnessConfig(base, _paths(paths), conditions, ref, sweep_scales is not None)


# --------------------------------------------------------------------------- statistics
def paired_difference(values: Sequence[float], reference: Sequence[float], level: float = 0.95) -> dict[str, Any]:
    """The paired comparison of ``values`` with ``reference`` (the same seeds, in order).

    The differences d_i = values_i - reference_i; their mean, and its ``level`` confidence
    interval mean +- t_{(1+level)/2, n-1} s_d / sqrt(n) (Student's t, s_d the sample std);
    the relative difference is 100 mean(d) / mean(reference) in %, its interval the
    difference's divided the same way.  One pair: no interval (None).
    """
    from scipy import stats  # the t quantile only

    a, b = np.asarray(values, dtype=float), np.asarray(reference, dtype=float)
    if a.shape != b.shape or a.ndim != 1 or a.size == 0:
        raise ValueError(f"paired values need equal, non-empty 1-D shapes, got {a.shape} and {b.shape}")
    d = a - b
    n, mean = d.size, float(d.mean())
    ci: list[float] | None = None
    if n > 1:
        half = float(stats.t.ppf(0.5 + level / 2.0, n - 1) * d.std(ddof=1) / math.sqrt(n))
        ci = [mean - half, mean + half]
    ref_mean = float(b.mean())

    def rel(x: float) -> float | None:
        return 100.0 * x / abs(ref_mean) if ref_mean else None

    return {
        "n": n,
        "mean_difference": mean,
        "ci95": ci,
        "reference_mean": ref_mean,
        "relative_percent": rel(mean),
        "relative_ci95": None if ci is None or not ref_mean else [rel(ci[0]), rel(ci[1])],
    }


def episode_values(episodes: Sequence[EpisodeResult], key: str) -> list[float] | None:
    """``key`` of each episode (its metrics or stats), None when one of them lacks it."""
    rows = [{**ep.metrics, **ep.stats} for ep in episodes]
    if not all(key in r for r in rows):
        return None
    return [float(r[key]) for r in rows]


def cell_summary(episodes: Sequence[EpisodeResult]) -> dict[str, Any]:
    """Mean, sample std (0 for one seed) and the per-seed values of :data:`REPORTED`."""
    out: dict[str, Any] = {"n": len(episodes), "steps": [int(ep.metrics["steps"]) for ep in episodes]}
    for key in REPORTED:
        values = episode_values(episodes, key)
        if values is None:
            continue
        arr = np.array(values)
        out[key] = {
            "mean": float(arr.mean()),
            "std": float(arr.std(ddof=1)) if arr.size > 1 else 0.0,
            "values": values,
        }
    ended = [ep.end_reason for ep in episodes if ep.end_reason]
    out["terminated_episodes"] = len(ended)
    out["termination"] = sorted(set(ended))
    return out


# --------------------------------------------------------------------------- the grid
@dataclass(frozen=True)
class RobustnessRun:
    """The episodes of every cell: {(path label, condition, agent name): episodes by seed}.

    ``guarded`` holds, for the cells whose agent commanded a wheel over the limit it knows on
    some seed, the same episodes behind the wheel-limit guard (:func:`run_robustness`).
    """

    config: RobustnessConfig
    cells: dict[tuple[str, Condition, str], list[EpisodeResult]]
    guarded: dict[tuple[str, Condition, str], list[EpisodeResult]] = field(default_factory=dict)

    def within_limit(self, key: tuple[str, Condition, str]) -> list[EpisodeResult]:
        """The episodes a cell is scored by within the limit: guarded if its agent broke the limit, else its own."""
        return self.guarded.get(key, self.cells[key])


@dataclass(frozen=True)
class _Cell:
    path: tuple[Any, str]
    condition: Condition
    spec: AgentSpec


def _cells(config: RobustnessConfig) -> list[_Cell]:
    cells = [_Cell(p, c, s) for p in config.paths for c in config.conditions for s in config.base.agents]
    # every cell is paired with the reference on the same path, robot and seeds
    cells += [_Cell(p, c, config.reference) for p in config.paths for c in config.conditions]
    unique: dict[tuple[str, Condition, str], _Cell] = {}
    for cell in cells:
        unique.setdefault((cell.path[1], cell.condition, cell.spec.name), cell)
    return list(unique.values())


def _run(task: Task) -> EpisodeResult:
    return run_episode(task.spec, task.config, task.seed, keep_trace=False)


def _label(task: Task) -> str:
    """``"MPC15 on eight (harsh x0.5) seed 3"``: the failing task in an error message."""
    cfg = task.config
    where = f"{task.spec.label} on {cfg.path_label} ({Condition(cfg.perturbation, cfg.perturbation_scale).label})"
    return where if task.seed is None else f"{where} seed {task.seed}"


def _tasks(config: RobustnessConfig, cells: Sequence[_Cell], guarded: bool) -> list[Task]:
    return [
        Task(replace(cell.spec, guarded=guarded), config.cell_config(cell.path, cell.condition), seed, False)
        for cell in cells
        for seed in config.seeds
    ]


def run_robustness(
    config: RobustnessConfig, progress: bool | None = None, guarded: bool | None = None
) -> RobustnessRun:
    """Every (path, perturbation, agent, seed) episode, on the pool or on Ray (``base.ray_address``).

    Args:
        config: the run.
        progress: the grid's progress (:func:`harness.grid.run_grid`).
        guarded: run the cells whose agent broke the limit it knows again behind the guard
            (a second grid, "guarded rollouts"); None: for the table, not for the sweep.
    """
    cells, n = _cells(config), len(config.seeds)
    base = config.base
    results = run_grid(_run, _tasks(config, cells, False), base.workers, progress, _label, base.ray_address)
    out = {(cell.path[1], cell.condition, cell.spec.name): results[i * n : (i + 1) * n] for i, cell in enumerate(cells)}
    redo = [cell for cell in cells if breaks_limit(out[(cell.path[1], cell.condition, cell.spec.name)])]
    if not (not config.sweep if guarded is None else guarded) or not redo:
        return RobustnessRun(config, out)
    again = run_grid(
        _run, _tasks(config, redo, True), base.workers, progress, _label, base.ray_address, desc="guarded rollouts"
    )
    fenced = {(cell.path[1], cell.condition, cell.spec.name): again[i * n : (i + 1) * n] for i, cell in enumerate(redo)}
    return RobustnessRun(config, out, fenced)


# --------------------------------------------------------------------------- the table
def _paired_rows(episodes: Sequence[EpisodeResult], base: Sequence[EpisodeResult]) -> dict[str, Any]:
    return {
        key: paired_difference(episode_values(episodes, key) or [], episode_values(base, key) or [])
        for key in ("episode_cost", "mse_position")
    }


def _standing(name: str, summary: dict[str, Any], guarded: bool) -> Standing:
    return Standing(name, summary["episode_cost"]["mean"], guarded, summary["terminated_episodes"])


def _rank_group(rows: list[dict[str, Any]]) -> None:
    """Each row's rank within the limit and raw, among the rows of its path and perturbation."""
    within = rank([_standing(r["agent"], r["guarded"] or r, r["guarded"] is not None) for r in rows])
    raw = rank([_standing(r["agent"], r, False) for r in rows])
    by_name = {r["agent"]: r for r in rows}
    for order, key in ((within, "within_limit"), (raw, "raw")):
        for k, standing in enumerate(order, start=1):
            by_name[standing.name].setdefault("rank", {})[key] = k


def table_document(run: RobustnessRun, command: str = "", elapsed_s: float = 0.0, run_id: str = "") -> dict[str, Any]:
    """robustness_table.json: every cell's summary, its paired comparison with the reference and its ranks.

    A cell whose agent broke the limit it knows also holds ``guarded``: the summary of its
    episodes behind the wheel-limit guard (None otherwise); ``paired_vs_reference_within_limit``
    pairs the episodes it is scored by within the limit with the reference's; ``rank`` is its
    place within the limit and raw among its path's and perturbation's agents.
    """
    config, ref = run.config, run.config.reference.name
    rows = []
    groups: dict[tuple[str, Condition], list[dict[str, Any]]] = {}
    for key, episodes in run.cells.items():
        path, cond, name = key
        row = {"path": path, "perturbation": cond.preset, "perturbation_scale": cond.scale, "agent": name}
        row.update(cell_summary(episodes))
        row["paired_vs_reference"] = _paired_rows(episodes, run.cells[(path, cond, ref)])
        row["guarded"] = cell_summary(run.guarded[key]) if key in run.guarded else None
        row["paired_vs_reference_within_limit"] = _paired_rows(
            run.within_limit(key), run.within_limit((path, cond, ref))
        )
        rows.append(row)
        groups.setdefault((path, cond), []).append(row)
    for group in groups.values():
        _rank_group(group)
    return {
        "run_id": run_id,
        "kind": "robustness table",
        "reference": {"agent": ref, "perturbation": "same as the row"},
        "seeds": len(config.base.seeds),
        "reset_seeds": list(config.base.seeds),
        "episode_seconds": config.base.episode_seconds,
        "steps": config.base.steps,
        "paths": [label for _, label in config.paths],
        "perturbations": [{"preset": c.preset, "scale": c.scale} for c in config.conditions],
        "agents": [s.name for s in config.base.agents],
        "command": command,
        "machine": machine_description(),
        "elapsed_s": round(elapsed_s, 2),
        "notes": list(config.base.notes),
        "cells": rows,
    }


def _num(value: float, decimals: int) -> str:
    if decimals and value != 0.0 and abs(value) < 0.5 * 10.0**-decimals:
        return f"{value:.1e}"
    return f"{value:.{decimals}f}"


def _mean_std(row: dict[str, Any], key: str, decimals: int) -> str:
    if key not in row:
        return "–"
    cell = row[key]
    text = _num(cell["mean"], decimals)
    return text + (f" ± {_num(cell['std'], decimals)}" if row["n"] > 1 else "")


def _paired(p: dict[str, Any], decimals: int) -> tuple[str, str]:
    diff = f"{p['mean_difference']:+.{decimals}f}"
    if p["ci95"] is not None:
        diff += f" [{p['ci95'][0]:+.{decimals}f}, {p['ci95'][1]:+.{decimals}f}]"
    rel = "n/a" if p["relative_percent"] is None else f"{p['relative_percent']:+.1f} %"
    if p["relative_ci95"] is not None:
        rel += f" [{p['relative_ci95'][0]:+.1f}, {p['relative_ci95'][1]:+.1f}]"
    return diff, rel


_TABLE_HEADER = (
    "| Rank | Agent | Episode cost | Δ cost vs {ref} [95 % CI] | Δ cost % [95 % CI] | MSE position (m²) "
    "| Travel (m) | Violations (steps) | Limit excess (m/s·s) | Solve median (ms) | Solve p99 (ms) "
    "| Solver failures (steps) | Ended early |"
)


def _table_line(k: int, label: str, row: dict[str, Any], paired: dict[str, Any]) -> str:
    """One ranked line from a cell's summary (its own or its guarded one) and its paired comparison."""
    diff, rel = _paired(paired["episode_cost"], 3)
    return (
        f"| {k} | {label} | {_mean_std(row, 'episode_cost', 3)} | {diff} | {rel} | "
        f"{_mean_std(row, 'mse_position', 4)} | {_mean_std(row, 'travel_distance', 3)} | "
        f"{_mean_std(row, 'saturated_steps', 1)} | {_mean_std(row, 'limit_excess', 4)} | "
        f"{_mean_std(row, 'solve_ms_median', 2)} | {_mean_std(row, 'solve_ms_p99', 2)} | "
        f"{_mean_std(row, 'failures', 1)} | {row['terminated_episodes']}/{row['n']} |"
    )


def format_table(doc: dict[str, Any]) -> str:
    """The robustness tables as Markdown: per path and perturbation, ranked within the limit, then raw."""
    ref = doc["reference"]["agent"]
    md: list[str] = []
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for row in doc["cells"]:
        groups.setdefault((row["path"], row["perturbation"], row["perturbation_scale"]), []).append(row)
    wanted = {(p["preset"], p["scale"]) for p in doc["perturbations"]}
    for (path, preset, scale), rows in groups.items():
        if (preset, scale) not in wanted:
            continue
        title = preset if scale == 1.0 else f"{preset} at scale {scale:g}"
        md += [f"### {path}, {title}", ""]
        for key, heading in (("within_limit", "Within the wheel limit"), ("raw", "Raw")):
            md += [
                f"{heading}:",
                "",
                _TABLE_HEADER.format(ref=ref),
                "|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
            ]
            for row in sorted(rows, key=lambda r: r["rank"][key]):
                within = key == "within_limit"
                guarded = within and row["guarded"] is not None
                label = Standing(row["agent"], 0.0, guarded).label
                paired = row["paired_vs_reference_within_limit" if within else "paired_vs_reference"]
                md.append(_table_line(row["rank"][key], label, row["guarded"] if guarded else row, paired))
            md.append("")
        md += [f"Paired with {ref} on this robot and these seeds.", ""]
    return "\n".join(md)


def _setup_text(doc: dict[str, Any]) -> str:
    seeds = doc["seeds"]
    reset = doc.get("reset_seeds", list(range(seeds)))
    start = (
        f"{seeds} random starts (env.reset(seed={seeds_text(tuple(reset))})), mean ± sample std"
        if seeds
        else "the paper's start (the plant drawn from seed 0)"
    )
    return (
        f"Paths {', '.join(doc['paths'])}; {start}; {doc['episode_seconds']:g} s ({doc['steps']} steps). "
        "Every number is on the true state (info['truth']): episode cost (the sum of the stage costs on the "
        "true errors), position MSE from the true errors, travel s(T) - s(0), violations = steps whose "
        "commanded wheel speeds exceeded the TRUE wheel limit, limit excess = the integral over the episode of "
        "the peak commanded wheel speed's excess over that limit (m/s x s). The paired comparison is against the "
        f"reference agent on the same robot and the same seeds: mean difference with its 95 % confidence "
        "interval (Student's t on the paired differences), and relative to the reference's mean. An episode "
        f"that left the path ended early (its cost covers fewer steps). {WITHIN_LIMIT_NOTE} On a perturbed robot "
        f"the guard knows only the nominal limit, so violations of the true one remain. {RAW_NOTE}"
    )


def document_markdown(title: str, setup: str, body: str, doc: dict[str, Any], json_name: str = "the JSON file") -> str:
    """A report's Markdown: the title, the setup, the tables, then the notes, command, machine and run id of ``doc``."""
    md = [f"# {title}", "", setup, "", body]
    if doc["notes"]:
        md += ["Notes:", "", *(f"- {n}" for n in doc["notes"]), ""]
    if doc["command"]:
        md.append(f"Command: `{doc['command']}`")
    md.append(f"Machine: {doc['machine']}; the rollouts took {doc['elapsed_s']:.1f} s.")
    if doc["run_id"]:
        md.append(f"Run: `{doc['run_id']}` (the same id as in {json_name}).")
    return "\n".join([*md, ""])


def _document_md(title: str, body: str, doc: dict[str, Any]) -> str:
    return document_markdown(title, _setup_text(doc) if doc["kind"] == "robustness table" else doc["setup"], body, doc)


def write_table(
    run: RobustnessRun,
    out: str | os.PathLike[str] | OutputDir,
    command: str = "",
    elapsed_s: float = 0.0,
    run_id: str = "",
) -> tuple[str, list[os.PathLike[str]]]:
    """Write robustness_table.md and robustness_table.json; returns (the tables, the files)."""
    folder = OutputDir.check(out)
    doc = table_document(run, command, elapsed_s, run_id)
    tables = format_table(doc)
    files = {
        TABLE_FILES[0]: _document_md("Robustness: agents on the perturbed robot", tables, doc).encode(),
        TABLE_FILES[1]: json_text(doc).encode(),
    }
    return tables, list(folder.publish(files))


# --------------------------------------------------------------------------- the sweep
def _band(values: Sequence[float]) -> dict[str, float]:
    arr = np.asarray(values, dtype=float)
    q25, q50, q75 = np.quantile(arr, [0.25, 0.5, 0.75])
    return {"median": float(q50), "q25": float(q25), "q75": float(q75), "mean": float(arr.mean())}


def sweep_points(run: RobustnessRun) -> list[dict[str, Any]]:
    """Per path, agent and scale: the cost ratio to the reference and the violation rate, by seed and banded."""
    ref = run.config.reference.name
    points = []
    for (path, cond, name), episodes in run.cells.items():
        base = run.cells[(path, cond, ref)]
        cost = np.array([ep.metrics["episode_cost"] for ep in episodes], dtype=float)
        ref_cost = np.array([ep.metrics["episode_cost"] for ep in base], dtype=float)
        ratio = (cost / ref_cost).tolist()
        rate = [ep.metrics["saturated_steps"] / max(1, ep.metrics["steps"]) for ep in episodes]
        points.append(
            {
                "path": path,
                "agent": name,
                "perturbation": cond.preset,
                "scale": cond.scale,
                "cost_ratio": {**_band(ratio), "values": ratio},
                "violation_rate": {**_band(rate), "values": rate},
                "episode_cost_mean": float(cost.mean()),
                "terminated_episodes": sum(1 for ep in episodes if ep.end_reason),
            }
        )
    return points


def sweep_document(run: RobustnessRun, command: str = "", elapsed_s: float = 0.0, run_id: str = "") -> dict[str, Any]:
    """robustness_sweep.json: the points, the settings and the machine."""
    config = run.config
    preset = config.conditions[0].preset
    seeds = config.base.seeds
    setup = (
        f"Perturbation {preset!r} at scales {', '.join(f'{c.scale:g}' for c in config.conditions)}; paths "
        f"{', '.join(label for _, label in config.paths)}; held-out seeds {seeds_text(seeds)} (random starts); "
        f"{config.base.episode_seconds:g} s episodes. Cost ratio: the episode cost on the true state divided by "
        f"{config.reference.name}'s at the same scale and seed; violation rate: steps whose commanded wheel speeds "
        "exceeded the TRUE wheel limit, per step. Median and 25-75 % band over the seeds."
    )
    return {
        "run_id": run_id,
        "kind": "robustness sweep",
        "reference": config.reference.name,
        "perturbation": preset,
        "scales": [c.scale for c in config.conditions],
        "seeds": len(seeds),
        "reset_seeds": list(seeds),
        "episode_seconds": config.base.episode_seconds,
        "paths": [label for _, label in config.paths],
        "agents": [s.name for s in config.base.agents],
        "setup": setup,
        "command": command,
        "machine": machine_description(),
        "elapsed_s": round(elapsed_s, 2),
        "notes": list(config.base.notes),
        "points": sweep_points(run),
    }


def format_sweep(doc: dict[str, Any]) -> str:
    """The sweep as Markdown: per path, cost ratio and violation rate (median [25 %, 75 %]) by scale."""
    md = []
    for path in doc["paths"]:
        agents = doc["agents"]
        md += [
            f"### {path}: cost ratio to {doc['reference']} / violation rate, median [25 %, 75 %]",
            "",
            "| Scale | " + " | ".join(agents) + " |",
            "|---:|" + "---:|" * len(agents),
        ]
        for scale in doc["scales"]:
            cells = []
            for name in agents:
                p = next(q for q in doc["points"] if q["path"] == path and q["agent"] == name and q["scale"] == scale)
                r, v = p["cost_ratio"], p["violation_rate"]
                ended = f", {p['terminated_episodes']} ended early" if p["terminated_episodes"] else ""
                cells.append(
                    f"{r['median']:.3f} [{r['q25']:.3f}, {r['q75']:.3f}] / "
                    f"{100 * v['median']:.1f} % [{100 * v['q25']:.1f}, {100 * v['q75']:.1f}]{ended}"
                )
            md.append(f"| {scale:g} | " + " | ".join(cells) + " |")
        md.append("")
    return "\n".join(md)


def plot_sweep(doc: dict[str, Any]) -> Any:
    """The sweep's figure: per path, cost ratio and violation rate against the scale, seed bands shaded."""
    from harness.plotting import _figure  # matplotlib: imported only when the figure is drawn

    paths = doc["paths"]
    fig = _figure(10.0, 3.6 * len(paths))
    axes = fig.subplots(len(paths), 2, squeeze=False)
    for row, path in enumerate(paths):
        ax_cost, ax_viol = axes[row]
        for name in doc["agents"]:
            pts = sorted(
                (p for p in doc["points"] if p["path"] == path and p["agent"] == name), key=lambda p: p["scale"]
            )
            x = [p["scale"] for p in pts]
            for ax, key, k in ((ax_cost, "cost_ratio", 1.0), (ax_viol, "violation_rate", 100.0)):
                med = [k * p[key]["median"] for p in pts]
                (line,) = ax.plot(x, med, marker="o", ms=3, label=name)
                ax.fill_between(
                    x,
                    [k * p[key]["q25"] for p in pts],
                    [k * p[key]["q75"] for p in pts],
                    alpha=0.2,
                    color=line.get_color(),
                )
        ax_cost.set_ylabel(f"episode cost / {doc['reference']}'s")
        ax_viol.set_ylabel("violation rate (% of steps)")
        for ax in (ax_cost, ax_viol):
            ax.set_xlabel(f"perturbation scale ({doc['perturbation']})")
            ax.grid(True, alpha=0.3)
            ax.set_title(f"{path}: median, 25-75 % over {doc['seeds']} seeds", fontsize=9)
        ax_cost.legend(fontsize=8)
    return fig


def write_sweep(
    run: RobustnessRun,
    out: str | os.PathLike[str] | OutputDir,
    plots: bool = True,
    command: str = "",
    elapsed_s: float = 0.0,
    run_id: str = "",
) -> tuple[str, list[os.PathLike[str]]]:
    """Write robustness_sweep.md, robustness_sweep.json and figures/robustness_sweep.png.

    Only these files are touched (``--out docs`` rewrites them there; the table in
    docs/robustness.md is a copy made by hand).
    """
    folder = OutputDir.check(out)
    doc = sweep_document(run, command, elapsed_s, run_id)
    tables = format_sweep(doc)
    files = {
        SWEEP_FILES[0]: _document_md("Robustness sweep over the perturbation scale", tables, doc).encode(),
        SWEEP_FILES[1]: json_text(doc).encode(),
    }
    if plots:
        from harness.plotting import figure_png  # matplotlib: only with figures

        files[SWEEP_FIGURE] = figure_png(plot_sweep(doc))
    return tables, list(folder.publish(files, owned=[SWEEP_FIGURE]))
