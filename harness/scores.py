"""Any agent scored on a suite of starts beside the MPC, ranked within the wheel limit and raw.

``evaluate.py --policy ZIP``, ``--agent module:callable`` or ``--suite NAME`` write this report
(``results.json`` and ``scores.md``); :func:`score` is the same from Python.  The starts are a
named suite (:mod:`harness.suites`) or the run's paths and seeds; every agent, the user's zips
and controllers (:mod:`harness.controllers`) as the catalogue's, runs on the same starts and
the same robot as the reference (MPC15 unless ``--reference``), and is scored:

- pooled over all starts: the mean episode cost (on the true state), its ratio to the
  reference's mean cost, and the paired difference from the reference on the same starts
  (mean, 95 % interval, in %), per path the cost ratio, the violations (steps with a commanded
  wheel over the TRUE limit: per episode and as a share of all steps), and the limit excess
  (the integral of the peak commanded wheel speed's excess over that limit, m/s x s);
- ranked twice (:mod:`harness.ranking`): within the wheel limit, where an agent that
  commanded a wheel over the limit it knows on any start is run again behind the wheel-limit
  guard and scored so ("guarded"), and raw.

The grid is the robustness table's (:func:`harness.robustness.run_robustness`): one
perturbation, the suite's paths, the process pool or Ray.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from harness.catalogue import AgentSpec
from harness.controllers import split_name
from harness.files import OutputDir, json_text, machine_description
from harness.grid import GUARD_STEPS, EpisodeResult, aggregate, breaks_limit, check_agents
from harness.ranking import RAW_NOTE, WITHIN_LIMIT_NOTE, Standing, rank
from harness.robustness import (
    RobustnessConfig,
    RobustnessRun,
    build_robustness,
    document_markdown,
    paired_difference,
    run_robustness,
)
from harness.settings import EvalConfig, EvaluationError, build_config
from harness.suites import SUITES, Suite, seeds_text, suite
from omr_gym.config import EPISODE_SECONDS

__all__ = [
    "SCORES_FILES",
    "ScoresConfig",
    "build_scores",
    "format_scores",
    "run_scores",
    "score",
    "scores_document",
    "write_scores",
]

#: The files the report writes into its output folder.
SCORES_FILES = ("results.json", "scores.md")
#: The suite name of a run whose starts are the run's own paths and seeds.
CUSTOM = "custom"


@dataclass(frozen=True)
class ScoresConfig:
    """A validated scores run (:func:`build_scores`).

    Attributes:
        grid: the agents, the paths, the one perturbation and the reference.
        suite: the suite's name (``"custom"`` for the run's own paths and seeds).
        description: one line on the starts.
    """

    grid: RobustnessConfig
    suite: str
    description: str

    @property
    def base(self) -> EvalConfig:
        """The agents, seeds, episode length, workers and Ray address."""
        return self.grid.base

    @property
    def starts(self) -> list[tuple[str, int | None]]:
        """Every (path, reset seed) pair, path by path (None: the paper's start)."""
        return [(label, seed) for _, label in self.grid.paths for seed in self.grid.seeds]

    @property
    def agents(self) -> list[AgentSpec]:
        """The scored agents in column order, the reference among them."""
        specs = list(self.base.agents)
        if all(s.name != self.grid.reference.name for s in specs):
            specs.append(self.grid.reference)
        return specs


def build_scores(
    base: EvalConfig,
    suite_name: str | None = None,
    paths: Sequence[str] | None = None,
    reference: str | None = None,
) -> ScoresConfig:
    """The scores run on ``base``'s agents over a suite, or over ``paths`` and ``base``'s seeds and robot.

    Args:
        base: the agents, the episode length, the workers and the Ray address; without a suite
            also the seeds and the perturbation.
        suite_name: a suite of :data:`harness.suites.SUITES`, or None for ``paths``.
        paths: the paths without a suite (default: ``base``'s one path).
        reference: the agent paired with every other (default: the suite's, MPC15).

    Raises:
        EvaluationError: an unknown suite or reference, a bad path, in one line.
    """
    if suite_name is not None:
        try:
            chosen: Suite = suite(suite_name)
        except ValueError as exc:
            raise EvaluationError(str(exc)) from None
        base = replace(
            base, seeds=chosen.seeds, perturbation=chosen.perturbation, perturbation_scale=chosen.perturbation_scale
        )
        grid = build_robustness(
            base, chosen.paths, chosen.perturbation, chosen.perturbation_scale, reference or chosen.reference
        )
        return ScoresConfig(grid, chosen.name, chosen.description)
    labels = list(paths) if paths is not None else [base.path_label]
    grid = build_robustness(base, labels, base.perturbation, base.perturbation_scale, reference)
    paper = SUITES["paper"]
    if tuple(labels) == paper.paths and not base.seeds and not base.perturbed:
        return ScoresConfig(grid, paper.name, paper.description)
    seeds = f"reset seeds {seeds_text(base.seeds)}" if base.seeds else "the paper's start"
    robot = base.perturbation if base.perturbed else "the nominal robot"
    return ScoresConfig(grid, CUSTOM, f"{seeds} on {', '.join(labels)}, {robot}")


def run_scores(config: ScoresConfig, progress: bool | None = None) -> RobustnessRun:
    """Every agent on every start, then behind the guard the agents that broke the limit."""
    return run_robustness(config.grid, progress, guarded=True)


# --------------------------------------------------------------------------- the document
def _pooled(run: RobustnessRun, name: str, guarded: bool) -> list[EpisodeResult]:
    """An agent's episodes over every path, in the order of :attr:`ScoresConfig.starts`."""
    cond = run.config.conditions[0]
    keys = [(label, cond, name) for _, label in run.config.paths]
    return [ep for key in keys for ep in (run.within_limit(key) if guarded else run.cells[key])]


def _costs(episodes: Sequence[EpisodeResult]) -> list[float]:
    return [float(ep.metrics["episode_cost"]) for ep in episodes]


def _ratio(episodes: Sequence[EpisodeResult], reference: Sequence[EpisodeResult]) -> float | None:
    """The ratio of the mean costs (pooled over the starts), None without a reference cost."""
    ref = sum(_costs(reference))
    return sum(_costs(episodes)) / ref if ref else None


def _score(config: ScoresConfig, run: RobustnessRun, name: str, guarded: bool) -> dict[str, Any]:
    """One agent's numbers over the starts (its raw or its within-the-limit episodes)."""
    ref = config.grid.reference.name
    eps, base = _pooled(run, name, guarded), _pooled(run, ref, guarded)
    cond = run.config.conditions[0]
    per_path = {}
    for _, label in config.grid.paths:
        mine = run.within_limit((label, cond, name)) if guarded else run.cells[(label, cond, name)]
        theirs = run.within_limit((label, cond, ref)) if guarded else run.cells[(label, cond, ref)]
        per_path[label] = {**aggregate(mine), "ratio_to_reference": _ratio(mine, theirs)}
    steps = sum(int(ep.metrics["steps"]) for ep in eps)
    over = sum(int(ep.metrics["saturated_steps"]) for ep in eps)
    return {
        **aggregate(eps),
        "ratio_to_reference": _ratio(eps, base),
        "paired_vs_reference": paired_difference(_costs(eps), _costs(base)),
        "violating_share": over / steps if steps else 0.0,
        "ended_early": sum(1 for ep in eps if ep.end_reason),
        "per_path": per_path,
        "episodes": [
            {
                "path": path,
                "seed": seed,
                "episode_cost": float(ep.metrics["episode_cost"]),
                "saturated_steps": int(ep.metrics["saturated_steps"]),
                "limit_excess": float(ep.metrics["limit_excess"]),
                GUARD_STEPS: int(ep.stats.get(GUARD_STEPS, 0)),
                "end": ep.end_reason,
            }
            for (path, seed), ep in zip(config.starts, eps, strict=True)
        ],
    }


def scores_document(
    run: RobustnessRun, config: ScoresConfig, command: str = "", elapsed_s: float = 0.0, run_id: str = ""
) -> dict[str, Any]:
    """The results.json of a scores run: the suite, its starts, every agent's scores and both rankings.

    ``agents[name]`` holds the raw scores (means and sample std over the starts, the ratio
    and the paired difference to the reference, the violations and the limit excess, per
    path and per episode), ``breaks_limit``, ``guarded`` (the same behind the wheel-limit
    guard, or None for an agent that never broke the limit it knows), and ``rank``.
    """
    agents: dict[str, dict[str, Any]] = {}
    for spec in config.agents:
        entry = _score(config, run, spec.name, guarded=False)
        fenced = breaks_limit(_pooled(run, spec.name, guarded=False))
        entry.update(
            {
                "kind": spec.kind,
                "source": spec.source,
                "saturation": spec.saturation,
                "breaks_limit": fenced,
                "guarded": _score(config, run, spec.name, guarded=True) if fenced else None,
            }
        )
        agents[spec.name] = entry
    within = rank(
        [
            Standing(
                n, (e["guarded"] or e)["episode_cost"], e["guarded"] is not None, (e["guarded"] or e)["ended_early"]
            )
            for n, e in agents.items()
        ]
    )
    raw = rank([Standing(n, e["episode_cost"], False, e["ended_early"]) for n, e in agents.items()])
    for order, key in ((within, "within_limit"), (raw, "raw")):
        for k, standing in enumerate(order, start=1):
            agents[standing.name].setdefault("rank", {})[key] = k
    base = config.base
    return {
        "run_id": run_id,
        "kind": "scores",
        "suite": config.suite,
        "suite_description": config.description,
        "starts": [[path, seed] for path, seed in config.starts],
        "scenario": base.start,
        "paths": [label for _, label in config.grid.paths],
        "seeds": len(base.seeds),
        "reset_seeds": list(base.seeds),
        "perturbation": {"preset": base.perturbation, "scale": base.perturbation_scale},
        "episode_seconds": base.episode_seconds,
        "steps": base.steps,
        "dt": base.dt,
        "reference": config.grid.reference.name,
        "ranking": {"within_limit": [s.label for s in within], "raw": [s.name for s in raw]},
        "command": command,
        "machine": machine_description(),
        "elapsed_s": round(elapsed_s, 2),
        "notes": list(base.notes),
        "agents": agents,
    }


# --------------------------------------------------------------------------- the tables
def _fmt(value: float | None, spec: str) -> str:
    return "–" if value is None else format(value, spec)


def _paired_text(p: dict[str, Any]) -> str:
    if p["relative_percent"] is None:
        return "n/a"
    text = f"{p['relative_percent']:+.1f} %"
    if p["relative_ci95"] is not None:
        text += f" [{p['relative_ci95'][0]:+.1f}, {p['relative_ci95'][1]:+.1f}]"
    return text


def _line(k: int, label: str, s: dict[str, Any], paths: Sequence[str], n: int) -> str:
    cost = f"{s['episode_cost']:.3f}" + (f" ± {s['episode_cost_std']:.3f}" if "episode_cost_std" in s else "")
    per_path = "".join(f" {_fmt(s['per_path'][p]['ratio_to_reference'], '.3f')} |" for p in paths)
    return (
        f"| {k} | {label} | {cost} | {_fmt(s['ratio_to_reference'], '.3f')} | {_paired_text(s['paired_vs_reference'])} "
        f"|{per_path} {s['saturated_steps']:.1f} | {100 * s['violating_share']:.1f} % | {s['limit_excess']:.4f} "
        f"| {s['ended_early']}/{n} |"
    )


def format_scores(doc: dict[str, Any]) -> str:
    """The two rankings as Markdown: within the wheel limit, then raw."""
    ref, paths, n = doc["reference"], doc["paths"], len(doc["starts"])
    per_path = "".join(f" {p} × {ref} |" for p in paths) if len(paths) > 1 else ""
    header = (
        f"| Rank | Agent | Episode cost | × {ref} | Δ cost vs {ref} % [95 % CI] |{per_path} Violations (steps) "
        "| Steps over the limit | Limit excess (m/s·s) | Ended early |"
    )
    rule = "|---:|---|---:|---:|---:|" + "---:|" * (len(paths) if len(paths) > 1 else 0) + "---:|---:|---:|---:|"
    shown = paths if len(paths) > 1 else []
    md: list[str] = []
    for key, heading, note in (
        ("within_limit", "Within the wheel limit", WITHIN_LIMIT_NOTE),
        ("raw", "Raw", RAW_NOTE),
    ):
        md += [f"### {heading}", "", note, "", header, rule]
        for name, entry in sorted(doc["agents"].items(), key=lambda item: item[1]["rank"][key]):
            guarded = key == "within_limit" and entry["guarded"] is not None
            label = Standing(name, 0.0, guarded).label
            md.append(_line(entry["rank"][key], label, entry["guarded"] if guarded else entry, shown, n))
        md.append("")
    return "\n".join(md)


def _setup(doc: dict[str, Any]) -> str:
    robot = doc["perturbation"]
    where = "the nominal robot" if robot["preset"] == "nominal" else f"the {robot['preset']!r} robot"
    if robot["scale"] != 1.0:
        where += f" at scale {robot['scale']:g}"
    return (
        f"Suite {doc['suite']}: {doc['suite_description']}; {len(doc['starts'])} starts on {where}, "
        f"{doc['episode_seconds']:g} s episodes ({doc['steps']} steps). Every agent runs on the same starts and robots "
        f"as {doc['reference']}. Episode cost: the sum of the stage costs on the true state (mean ± sample std over "
        f"the starts); × {doc['reference']}: the ratio of the mean costs; Δ: the paired difference from "
        f"{doc['reference']} on the same starts, in % of its mean (95 % interval, Student's t). Violations: steps "
        "with a commanded wheel over the TRUE wheel limit, per episode and as a share of all steps; limit excess: "
        "the integral of the peak commanded wheel speed's excess over that limit, per episode (m/s x s). An episode "
        "that left the path ended early: its cost covers fewer steps, so such an agent is ranked after those "
        "whose episodes all ran their time."
    )


def scores_markdown(doc: dict[str, Any]) -> str:
    """scores.md: the title, the setup, both rankings, the notes, the command, the machine and the run id."""
    return document_markdown(
        "Scores: agents ranked within the wheel limit and raw", _setup(doc), format_scores(doc), doc, SCORES_FILES[0]
    )


def write_scores(
    run: RobustnessRun,
    config: ScoresConfig,
    out: str | os.PathLike[str] | OutputDir,
    command: str = "",
    elapsed_s: float = 0.0,
    run_id: str = "",
) -> tuple[str, list[os.PathLike[str]]]:
    """Write results.json and scores.md together; returns (the tables, the files)."""
    folder = OutputDir.check(out)
    doc = scores_document(run, config, command, elapsed_s, run_id)
    files = {SCORES_FILES[0]: json_text(doc).encode(), SCORES_FILES[1]: scores_markdown(doc).encode()}
    return format_scores(doc), list(folder.publish(files))


# --------------------------------------------------------------------------- from Python
def score(
    *agents: Any,
    suite: str = "heldout",
    catalogue: Sequence[str] = (),
    reference: str | None = None,
    episode_seconds: float = EPISODE_SECONDS,
    workers: int = 1,
    observation: str | None = None,
    saturation: str | None = None,
    ray_address: str | None = None,
    progress: bool | None = None,
    out: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """Score agents on a suite beside the reference: the results dict of ``evaluate.py --policy/--agent``.

    Each agent is checked on the env (one step) before any rollout, then every agent runs on
    the suite's starts; an agent that broke the wheel limit it knows runs again behind the
    guard (the module docstring).

    Args:
        *agents: each a Stable-Baselines3 zip (a path, ``"NAME=path.zip"``), a
            ``"[NAME=]module:callable"`` factory (:mod:`harness.controllers`), or, run in this
            process only (``workers=1``, no Ray), a controller object (``reset()``,
            ``act(obs, info) -> u_R`` in m/s) or a factory returning one (called with the env
            when it has a required positional parameter, else with nothing).
        suite: a suite of :data:`harness.suites.SUITES` (``"paper"``, ``"heldout"``,
            ``"realistic"``, ...).
        catalogue: catalogue agents to score beside them (``("FS", "PPO")``).
        reference: the agent paired with every other (default: the suite's, MPC15).
        episode_seconds: the episode's length in s.
        workers: processes for the rollouts.
        observation: the variant of a zip without metadata whose spaces do not say it, and of
            the controllers' env (default ``"errors"``).
        saturation: the env's strategy for the agents whose strategy is a setting (default clip).
        ray_address: run the grid on Ray (docs/scaling.md).
        progress: the grid's progress on stderr (None: a bar on a terminal, lines otherwise).
        out: also write results.json and scores.md into this folder.

    Returns:
        The results.json content (:func:`scores_document`).

    Raises:
        EvaluationError: a bad argument or an agent that fails its check, in one line.
        harness.grid.RolloutError: a rollout failed.
    """
    zips: list[str] = []
    controllers: list[Any] = []
    for agent in agents:
        if isinstance(agent, str | os.PathLike):
            text = os.fspath(agent)
            _, entry = split_name(text)
            (controllers if ":" in entry and not Path(entry).is_file() else zips).append(text)
        else:
            controllers.append(agent)
    base = build_config(
        agents=list(catalogue),
        episode_seconds=episode_seconds,
        workers=workers,
        ray_address=ray_address,
        saturation=saturation,
        policies=zips,
        controllers=controllers,
        observation=observation,
    )
    config = build_scores(base, suite, reference=reference)
    check_agents(config.grid.cell_config(config.grid.paths[0], config.grid.conditions[0]))
    run = run_scores(config, progress)
    doc = scores_document(run, config, command=f"harness.scores.score(suite={config.suite!r})")
    if out is not None:
        write_scores(run, config, out, doc["command"])
    return doc
