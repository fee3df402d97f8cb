"""The baselines table: the shipped PPO and SAC recipes trained from scratch by rl-zoo3 against MPC15.

``python benchmarks/baselines.py`` regenerates ``docs/baselines.md`` and
``docs/figures/baselines_*.png`` from this module.  Each run is the documented rl-zoo3 command
(``python -m rl_zoo3.train ... --conf-file <shipped recipe>``) in a child process that dies
with this one (:func:`run_tied`: SIGINT, SIGTERM, even SIGKILL of the caller end it), with
checkpoints every ``save_freq`` steps; the checkpoints give the learning curve (the paper
scenario's cost as a ratio to MPC15's), the final model (or, with validation during
training, rl-zoo3's best model: :func:`selected_model`) gives the table: the paper scenario
and 20 held-out random starts (``reset(seed=0..19)``) on the eight, a circle and random
curves (the ``heldout`` suite of :mod:`harness.suites`).  Training seeds are ``1000 * (k + 1)``
for seed index k: rl-zoo3 seeds sub-env i with ``seed + i`` and later episodes draw from those
generators, so no evaluation seed is ever a training reset seed.  MPC15's episode costs are
computed once and cached as JSON.

Every result carries, beside the costs, the steps with a commanded wheel over q_max
(``saturated``) and the integral of the excess (``excess``, m/s x s).  :func:`ranking_table`
ranks the controllers two ways (:mod:`harness.ranking`): within the wheel limit (a
controller that saturated on any evaluation episode is scored by its evaluation behind the
wheel-limit guard, ``guarded``, and marked so) and raw.
"""

from __future__ import annotations

import json
import math
import os
import re
import resource
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents.constant import ConstantSpeedAgent
from agents.tied import start_tied
from harness.ranking import RAW_NOTE, WITHIN_LIMIT_NOTE, Standing, rank
from harness.signals import STOP_SIGNALS
from harness.suites import HELD_OUT_PATHS, HELD_OUT_SEEDS, VALIDATION_SEED
from harness.zoo import eval_env_kwargs_args, run_directory
from omr_gym import ENV_ID
from omr_gym.guard import GuardedAgent
from omr_gym.hyperparams import algorithm, recipe
from omr_gym.rollout import rollout

__all__ = [
    "EVALUATIONS",
    "EVAL_EPISODES",
    "HELD_OUT_PATHS",
    "HELD_OUT_SEEDS",
    "VALIDATION_SEEDS",
    "Run",
    "breaks_limit",
    "cached_mpc_reference",
    "checkpoints",
    "ended_early",
    "episodes",
    "evaluate_controller",
    "limit_excess",
    "merge_results",
    "plot_learning_curves",
    "ranking_table",
    "ratios",
    "run_tied",
    "saturated_fraction",
    "seed_table",
    "select_on_validation",
    "selected_model",
    "table",
    "train",
    "train_seed",
    "validated_rows",
    "validation_costs",
]

#: The observation variant the shipped recipes train on.
OBSERVATION = "extended"
#: Seconds between two looks at a training's end (an interrupt that is not a signal ends the wait).
POLL_SECONDS = 0.5
#: Episodes per validation of :func:`train` (rl-zoo3's ``--eval-episodes``).
EVAL_EPISODES = 20
#: Validations per run in ``benchmarks/baselines.py`` (``--eval-freq`` = budget / this).
EVALUATIONS = 12
#: The reset seeds of checkpoint selection (:func:`validation_costs`), on each held-out path:
#: as many starts as the held-out suite, never one of its starts nor a training reset.
VALIDATION_SEEDS: tuple[int, ...] = tuple(range(VALIDATION_SEED, VALIDATION_SEED + len(HELD_OUT_SEEDS)))


def train_seed(index: int) -> int:
    """The rl-zoo3 ``--seed`` of seed index ``index`` (0, 1, 2, ...): 1000, 2000, ...

    Args:
        index: The seed's index in the table.

    Returns:
        The seed, far from the held-out evaluation seeds 0..19.
    """
    return 1000 * (index + 1)


def evaluate_controller(
    agent: Any,
    *,
    paths: Sequence[str] = HELD_OUT_PATHS,
    seeds: Iterable[int] = HELD_OUT_SEEDS,
    paper: bool = True,
    held_out: bool = True,
) -> dict[str, Any]:
    """Episode costs and saturated steps of ``agent`` on the paper scenario and the held-out starts.

    Args:
        agent: A controller (``reset()``, ``act(obs, info) -> u_R`` in m/s); the envs give it
            its ``env_observation`` if it has one (a policy trained on another variant), else
            the extended observation.
        paths: The held-out paths.
        seeds: The held-out reset seeds.
        paper: Run the paper scenario (``reset(options={"scenario": "paper"})`` on the eight).
        held_out: Run the held-out starts.

    Returns:
        ``{"paper": {"cost", "saturated", "excess", "travel", "end"}, "held_out": {path: {"cost": [...],
        "saturated": [...], "excess": [...], "end": [...]}}}`` (the keys that were run); ``excess``
        is the episode's ``limit_excess`` (m/s x s); ``end`` is the episode's
        :attr:`~omr_gym.rollout.Episode.end_reason` (``"off path"`` or None on these closed
        paths): an episode that leaves the path stops accumulating cost, so its cost alone
        would flatter it.
    """
    out: dict[str, Any] = {}
    observation = getattr(agent, "env_observation", OBSERVATION)
    if paper:
        env = gym.make(ENV_ID, observation=observation)
        ep = rollout(env, agent, options={"scenario": "paper"})
        out["paper"] = _paper_record(ep)
    if held_out:
        out["held_out"] = {}
        for path in paths:
            env = gym.make(ENV_ID, path=path, observation=observation)
            eps = [rollout(env, agent, seed=seed) for seed in seeds]
            out["held_out"][path] = _held_out_record(eps)
    return out


def _paper_record(ep: Any) -> dict[str, Any]:
    """What the table keeps of the paper-scenario episode (an :class:`omr_gym.rollout.Episode`)."""
    return {
        "cost": ep.cost,
        "saturated": ep.metrics.saturated_steps,
        "excess": ep.metrics.limit_excess,
        "travel": ep.travel,
        "end": ep.end_reason,
    }


def _held_out_record(eps: Sequence[Any]) -> dict[str, list[Any]]:
    """What the table keeps of one path's held-out episodes, in seed order."""
    return {
        "cost": [e.cost for e in eps],
        "saturated": [e.metrics.saturated_steps for e in eps],
        "excess": [e.metrics.limit_excess for e in eps],
        "end": [e.end_reason for e in eps],
    }


def cached_mpc_reference(cache: str | os.PathLike[str], horizon: int = 15) -> dict[str, Any]:
    """MPC``horizon``'s costs on the evaluation episodes, computed once and cached as JSON.

    Args:
        cache: The JSON file (read if it exists, else written).
        horizon: The MPC horizon.

    Returns:
        As :func:`evaluate_controller`, plus ``"constant"``: constant u_ref on the same episodes,
        and ``"constant_guarded"``: the same behind the wheel-limit guard (added to a cache
        written before it existed).
    """
    cache = Path(cache)
    if cache.is_file():
        cached = json.loads(cache.read_text())
        if "constant_guarded" not in cached:
            cached["constant_guarded"] = evaluate_controller(GuardedAgent(ConstantSpeedAgent(0.2)))
            cache.write_text(json.dumps(cached, indent=1))
        return cached

    from agents.mpc import MPCAgent  # CasADi: only the MPC reference needs it

    result: dict[str, Any] = {"horizon": horizon}
    start = time.perf_counter()
    env = gym.make(ENV_ID, observation=OBSERVATION)
    ep = rollout(env, MPCAgent.from_env(env, horizon=horizon), options={"scenario": "paper"})
    result["paper"] = _paper_record(ep)
    result["held_out"] = {}
    for path in HELD_OUT_PATHS:
        env = gym.make(ENV_ID, path=path, observation=OBSERVATION)
        mpc = MPCAgent.from_env(env, horizon=horizon, jit=path != "random")
        eps = [rollout(env, mpc, seed=seed) for seed in HELD_OUT_SEEDS]
        result["held_out"][path] = _held_out_record(eps)
    result["constant"] = evaluate_controller(ConstantSpeedAgent(0.2))
    result["constant_guarded"] = evaluate_controller(GuardedAgent(ConstantSpeedAgent(0.2)))
    result["wall_time_s"] = time.perf_counter() - start
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(result, indent=1))
    return result


@dataclass(frozen=True)
class Run:
    """One training run: what it was and where rl-zoo3 wrote it.

    Attributes:
        algo: The recipe's name (``"ppo"``, ``"ppo_guarded"``, ...).
        seed: The rl-zoo3 ``--seed``.
        steps: The budget ``-n`` in env steps.
        folder: The run folder (``<log>/<algo>/OMRPathFollow-v0_<id>``).
        wall_time_s: The training's wall time in s.
        cpu_time_s: The training process's CPU time (user + system) in s: on a shared
            machine, what the run would take on a core of its own.
    """

    algo: str
    seed: int
    steps: int
    folder: Path
    wall_time_s: float
    cpu_time_s: float = math.nan


def train(
    algo: str,
    seed: int,
    steps: int,
    log_folder: str | os.PathLike[str],
    save_freq: int,
    eval_freq: int = -1,
    eval_episodes: int = EVAL_EPISODES,
) -> Run:
    """Train the shipped recipe ``algo`` from scratch: the documented rl-zoo3 command.

    With ``eval_freq`` > 0, rl-zoo3's EvalCallback runs the deterministic policy every
    ``eval_freq`` env steps for ``eval_episodes`` episodes of the recipe's env (its
    ``env_kwargs``: training paths and random starts, the paper's cost, no reward
    normalisation; one eval env seeded with ``seed``, so never a held-out reset seed) and
    keeps the best mean return as ``best_model.zip`` (:func:`selected_model`).

    Args:
        algo: The recipe's name (:func:`omr_gym.hyperparams.recipe`: ``"ppo"``, ``"sac"`` or
            ``<algorithm>_<variant>``); rl-zoo3's ``--algo`` is its algorithm.
        seed: rl-zoo3's ``--seed`` (:func:`train_seed`).
        steps: The budget in env steps (``-n``).
        log_folder: rl-zoo3's ``-f``.
        save_freq: Checkpoint every this many env steps (``--save-freq``; rl-zoo3 divides it
            by ``n_envs`` for SB3's CheckpointCallback).
        eval_freq: Validate every this many env steps (``--eval-freq``; -1: never).
        eval_episodes: Episodes per validation (``--eval-episodes``).

    Returns:
        The :class:`Run`.

    Raises:
        RuntimeError: rl-zoo3 failed (its output's tail in the message).
    """
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", algorithm(algo), "--env", ENV_ID, "--gym-packages", "omr_gym",
        "--conf-file", str(recipe(algo)), "-n", str(steps), "--seed", str(seed), "-f", str(log_folder),
        "--save-freq", str(save_freq), "--eval-freq", str(eval_freq), "--eval-episodes", str(eval_episodes),
        "--n-eval-envs", "1", "--num-threads", "1",
        "--verbose", "0", *eval_env_kwargs_args(algo),
    ]  # fmt: skip
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")])}
    start, before = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
    returncode, output = run_tied(cmd, cwd=root, env=env)
    elapsed, after = time.perf_counter() - start, resource.getrusage(resource.RUSAGE_CHILDREN)
    if returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit status {returncode}):\n{output[-5000:]}")
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return Run(algo, seed, steps, run_directory(log_folder, algorithm(algo)), elapsed, cpu)


def run_tied(cmd: Sequence[str], **popen: Any) -> tuple[int, str]:
    """Run ``cmd`` as a child that dies with this process; (its exit status, its output and errors).

    The child is :func:`agents.tied.start_tied`'s: killed with its process group when this
    process ends without stopping it (SIGKILL included), and killed at once by any exception
    while it runs, so that SIGINT or SIGTERM under :func:`harness.signals.run_cli`
    (``benchmarks/baselines.py``) stops the training with the command line.

    Raises:
        KeyboardInterrupt: a stop signal ended the child (it was sent to the process group).
    """
    child = start_tied(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **popen)
    output = child.communicate(POLL_SECONDS).decode(errors="replace")
    stopped_by = child.signal_of_end()
    if stopped_by in STOP_SIGNALS:
        raise KeyboardInterrupt(f"the training was stopped by {signal.Signals(stopped_by).name}")
    return int(child.proc.returncode), output


def selected_model(folder: str | os.PathLike[str]) -> Path:
    """The model the table evaluates: rl-zoo3's ``best_model.zip`` if validation ran, else the last model.

    Args:
        folder: The run folder.

    Returns:
        The zip.
    """
    best = Path(folder) / "best_model.zip"
    return best if best.is_file() else Path(folder) / f"{ENV_ID}.zip"


def validation_costs(
    folder: str | os.PathLike[str],
    guard: bool = False,
    *,
    paths: Sequence[str] = HELD_OUT_PATHS,
    seeds: Sequence[int] = VALIDATION_SEEDS,
) -> list[tuple[int, str, float]]:
    """The mean episode cost on the validation starts of each checkpoint and of the final model.

    The starts are those of the held-out suite with other reset seeds (:data:`VALIDATION_SEEDS`:
    the same paths, 1200-step episodes and cost, no start in common), so a model chosen on them
    is rated on the held-out starts without having been chosen there.

    Args:
        folder: The run folder (its ``rl_model_<n>_steps.zip`` and ``OMRPathFollow-v0.zip``).
        guard: Evaluate behind the wheel-limit guard (a recipe that trains behind it).
        paths: The validation paths.
        seeds: The validation reset seeds.

    Returns:
        (env steps, zip file name, mean episode cost), by steps; the last model comes last,
        labelled with the last checkpoint's steps (SB3 saves that checkpoint during the last
        rollout, before the last update, so the two differ).
    """
    from harness.zoo import load_agent

    found = checkpoints(folder)
    last = found[-1][0] if found else 0  # the last model: after the last checkpoint
    out = []
    for steps, model in [*found, (last, Path(folder) / f"{ENV_ID}.zip")]:
        result = evaluate_controller(load_agent(model, guard=guard), paths=paths, seeds=seeds, paper=False)
        costs = [c for path in paths for c in result["held_out"][path]["cost"]]
        out.append((steps, model.name, float(np.mean(costs))))
    return out


def select_on_validation(costs: Sequence[Sequence[Any]]) -> str:
    """The zip with the lowest validation cost (:func:`validation_costs`); a tie goes to the later model."""
    if not costs:
        raise ValueError("no validated model to select from")
    best = min(range(len(costs)), key=lambda i: (costs[i][2], -i))
    return str(costs[best][1])


def validated_rows(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The runs as rated on the validation starts' choice (``benchmarks/baselines.py --select validation``).

    Each row has its ``selected`` model's evaluations (``model``, ``final``, ``guarded``,
    ``raw``) in place of the last model's; rows not validated yet are left out.
    """
    return [{**row, **row["selected"]} for row in rows if "selected" in row]


def checkpoints(folder: str | os.PathLike[str]) -> list[tuple[int, Path]]:
    """The run's checkpoints ``rl_model_<n>_steps.zip`` as (env steps, path), by steps.

    Args:
        folder: The run folder.

    Returns:
        The checkpoints, then the final model at the largest step count seen (if not a checkpoint).
    """
    found = []
    for path in Path(folder).glob("rl_model_*_steps.zip"):
        match = re.fullmatch(r"rl_model_(\d+)_steps\.zip", path.name)
        if match:
            found.append((int(match.group(1)), path))
    return sorted(found)


def ratios(result: Mapping[str, Any], reference: Mapping[str, Any]) -> dict[str, float]:
    """Cost ratios to the reference: the paper scenario, each held-out path and all held-out starts.

    The held-out ratio of a path is the ratio of the mean costs over its starts.

    Args:
        result: From :func:`evaluate_controller`.
        reference: MPC15's (:func:`cached_mpc_reference`).

    Returns:
        ``{"paper": r, "eight": r, "circle": r, "random": r, "held_out": r}`` (what was run).
    """
    out: dict[str, float] = {}
    if "paper" in result:
        out["paper"] = result["paper"]["cost"] / reference["paper"]["cost"]
    if "held_out" in result:
        ours = theirs = 0.0
        for path, costs in result["held_out"].items():
            mine, ref = np.asarray(costs["cost"]), np.asarray(reference["held_out"][path]["cost"][: len(costs["cost"])])
            out[path] = float(mine.mean() / ref.mean())
            ours, theirs = ours + float(mine.sum()), theirs + float(ref.sum())
        out["held_out"] = ours / theirs
    return out


def merge_results(files: Sequence[str | os.PathLike[str]]) -> list[dict[str, Any]]:
    """The runs of several ``results.json`` files (``benchmarks/baselines.py``) as one list.

    Two streams of trainings side by side write two files (each its own ``--out``); this
    reads them for one table.  A run is identified by its ``algo``, ``seed``, ``steps`` and
    ``recipe`` digest: one that appears again (in the same or a later file) replaces the
    earlier, in the earlier's place, as a second ``benchmarks/baselines.py`` call would keep
    only one.

    Args:
        files: The results files, in order.

    Returns:
        The runs, each a dict as the file holds it.

    Raises:
        ValueError: A file that is missing, not JSON, or not a list of runs with ``algo``
            and ``seed`` (the message names the file).
    """
    merged: dict[tuple[Any, ...], dict[str, Any]] = {}
    for file in files:
        try:
            rows = json.loads(Path(file).read_text())
        except (OSError, ValueError) as error:
            raise ValueError(f"results file {str(file)!r}: {error}") from None
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "algo" in r and "seed" in r for r in rows):
            raise ValueError(f"results file {str(file)!r} is not a list of runs with 'algo' and 'seed'")
        for row in rows:
            merged[(row["algo"], row["seed"], row.get("steps"), row.get("recipe"))] = row
    return list(merged.values())


def saturated_fraction(result: Mapping[str, Any]) -> float:
    """Saturated steps over all held-out episodes, as a fraction of their steps (1200 each)."""
    counts = [n for costs in result["held_out"].values() for n in costs["saturated"]]
    return float(sum(counts)) / (1200.0 * len(counts))


def limit_excess(result: Mapping[str, Any]) -> float | None:
    """The mean limit excess per held-out episode, m/s x s (None for a result recorded before it was)."""
    values = [x for costs in result["held_out"].values() for x in costs.get("excess", [None])]
    return None if not values or any(x is None for x in values) else float(np.mean(values))


def breaks_limit(result: Mapping[str, Any]) -> bool:
    """Whether any episode of ``result`` (paper scenario or held-out start) saturated a wheel."""
    counts = [result["paper"]["saturated"]] if "paper" in result else []
    counts += [n for costs in result.get("held_out", {}).values() for n in costs["saturated"]]
    return any(n > 0 for n in counts)


def ended_early(result: Mapping[str, Any]) -> int:
    """Episodes of ``result`` (paper scenario and held-out starts) that ended before their 1200 steps.

    On the evaluation's closed paths the only early end is leaving the path; such an episode's
    cost covers only the steps before, so the table's ratios are comparable only where this is 0.
    """
    ends = [result["paper"].get("end")] if "paper" in result else []
    ends += [end for costs in result.get("held_out", {}).values() for end in costs.get("end", [])]
    return sum(end is not None for end in ends)


def episodes(result: Mapping[str, Any]) -> int:
    """Episodes in ``result``: the paper scenario's (if run) and every held-out start's."""
    held_out = result.get("held_out", {}).values()
    return int("paper" in result) + sum(len(costs["cost"]) for costs in held_out)


def _mean_std(values: Sequence[float], digits: int = 3) -> str:
    v = np.asarray(values, dtype=float)
    return f"{v.mean():.{digits}f} ± {v.std():.{digits}f}" if len(v) > 1 else f"{v.mean():.{digits}f}"


def _raw(row: Mapping[str, Any]) -> Mapping[str, Any]:
    """The raw network's evaluation of a run: ``raw`` for a policy rated behind the guard, else ``final``."""
    return row.get("raw", row["final"])


def table(rows: Sequence[Mapping[str, Any]], reference: Mapping[str, Any]) -> str:
    """The Markdown table of the runs' final models, one line per algorithm (mean ± std over seeds).

    The saturated columns count the raw network's steps over the wheel limit: those of
    ``final``, or of ``raw`` where the row has one (a recipe trained behind the guard is
    rated behind it, where no step is over the limit by construction).

    Args:
        rows: One per run: ``algo``, ``seed``, ``steps``, ``wall_time_s``, ``final`` (from
            :func:`evaluate_controller`), optionally ``raw`` (the same model without the guard).
        reference: MPC15's costs, with ``constant`` (constant u_ref).

    Returns:
        The table's Markdown.
    """
    lines = [
        "| controller | seeds | env steps | wall time / seed | paper | held-out (all 60) | eight | circle | random "
        "| paper saturated steps | held-out saturated | held-out limit excess (m/s·s) | ended early |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    const = reference["constant"]
    cr = ratios(const, reference)
    lines.append(
        f"| MPC15 | - | - | - | 1.000 ({reference['paper']['cost']:.3f}) | 1.000 | 1.000 | 1.000 | 1.000 "
        f"| {reference['paper']['saturated']} | {saturated_fraction(reference):.1%} | {_excess(reference)} "
        f"| {ended_early(reference)} |"
    )
    lines.append(
        f"| constant u_ref | - | - | - | {cr['paper']:.3f} | {cr['held_out']:.3f} | {cr['eight']:.3f} "
        f"| {cr['circle']:.3f} | {cr['random']:.3f} | {const['paper']['saturated']} | {saturated_fraction(const):.1%} "
        f"| {_excess(const)} | {ended_early(const)} |"
    )
    for algo in sorted({row["algo"] for row in rows}):
        mine = [row for row in rows if row["algo"] == algo]
        rs = [ratios(row["final"], reference) for row in mine]
        cells = [_mean_std([r[key] for r in rs]) for key in ("paper", "held_out", "eight", "circle", "random")]
        sat = _mean_std([_raw(row)["paper"]["saturated"] for row in mine], digits=0)
        held = np.mean([saturated_fraction(_raw(row)) for row in mine])
        steps = ", ".join(sorted({str(row["steps"]) for row in mine}))
        wall = _mean_std([row["wall_time_s"] for row in mine], digits=0) + " s"
        early = sum(ended_early(row["final"]) for row in mine)
        total = sum(episodes(row["final"]) for row in mine)
        excess = _excess_mean([row["final"] for row in mine])
        lines.append(
            f"| {algo.upper()} | {len(mine)} ({', '.join(str(row['seed']) for row in mine)}) | {steps} | {wall} "
            f"| {' | '.join(cells)} | {sat} | {held:.1%} | {excess} | {early} of {total} |"
        )
    return "\n".join(lines)


def _excess(result: Mapping[str, Any]) -> str:
    value = limit_excess(result)
    return "-" if value is None else f"{value:.4f}"


def _excess_mean(results: Sequence[Mapping[str, Any]]) -> str:
    values = [limit_excess(r) for r in results]
    return "-" if any(v is None for v in values) else f"{float(np.mean([v for v in values if v is not None])):.4f}"


def _ranked_row(
    name: str, results: Sequence[Mapping[str, Any]], reference: Mapping[str, Any], guarded: bool
) -> tuple[Standing, str]:
    """A controller's standing (by the mean held-out ratio over its seeds) and its table cells."""
    rs = [ratios(r, reference) for r in results]
    cells = " | ".join(_mean_std([r[key] for r in rs]) for key in ("paper", "held_out", "eight", "circle", "random"))
    early = sum(ended_early(r) for r in results)
    held = float(np.mean([saturated_fraction(r) for r in results]))
    paper_sat = _mean_std([r["paper"]["saturated"] for r in results], digits=0)
    standing = Standing(name, float(np.mean([r["held_out"] for r in rs])), guarded, early)
    text = (
        f"{cells} | {paper_sat} | {held:.1%} | {_excess_mean(results)} | {early} of {sum(episodes(r) for r in results)}"
    )
    return standing, text


def ranking_table(rows: Sequence[Mapping[str, Any]], reference: Mapping[str, Any], within_limit: bool) -> str:
    """The controllers ranked by their held-out cost ratio to MPC15: within the wheel limit, or raw.

    Within the limit, a controller that saturated a wheel on any evaluation episode (of any
    seed) is scored by its evaluation behind the wheel-limit guard (the rows' ``guarded``;
    ``reference["constant_guarded"]`` for constant u_ref) and marked "(guarded)"; an algorithm
    with a seed that has no guarded evaluation is left out, with a line saying so.  Raw: every
    controller as it acts.  Ratios are means ± std over the seeds.

    Args:
        rows: As :func:`table`, with ``guarded`` (:func:`evaluate_controller` behind the guard).
        reference: MPC15's costs, with ``constant`` (and ``constant_guarded``).
        within_limit: Which ranking.

    Returns:
        The note and the table's Markdown.
    """
    entries: list[tuple[Standing, str]] = [_ranked_row("MPC15", [reference], reference, False)]
    missing = []
    const = reference["constant"]
    if within_limit and breaks_limit(const):
        if "constant_guarded" in reference:
            entries.append(_ranked_row("constant u_ref", [reference["constant_guarded"]], reference, True))
        else:
            missing.append("constant u_ref")
    else:
        entries.append(_ranked_row("constant u_ref", [const], reference, False))
    for algo in sorted({row["algo"] for row in rows}):
        mine = [row for row in rows if row["algo"] == algo]
        fenced = within_limit and any(breaks_limit(row["final"]) for row in mine)
        if fenced and not all("guarded" in row for row in mine):
            missing.append(algo.upper())
            continue
        entries.append(
            _ranked_row(algo.upper(), [row["guarded" if fenced else "final"] for row in mine], reference, fenced)
        )
    order = rank([standing for standing, _ in entries])
    by_name = {standing.name: text for standing, text in entries}
    lines = [
        WITHIN_LIMIT_NOTE if within_limit else RAW_NOTE,
        "",
        "| rank | controller | paper | held-out (all 60) | eight | circle | random | paper saturated steps "
        "| held-out saturated | held-out limit excess (m/s·s) | ended early |",
        "|---:|---|---|---|---|---|---|---|---|---|---|",
    ]
    lines += [f"| {k} | {s.label} | {by_name[s.name]} |" for k, s in enumerate(order, start=1)]
    if missing:
        lines += ["", f"Not ranked (no guarded evaluation recorded): {', '.join(missing)}."]
    return "\n".join(lines)


def seed_table(rows: Sequence[Mapping[str, Any]], reference: Mapping[str, Any]) -> str:
    """The Markdown table of every run: one line per algorithm and seed, with its wall time and load.

    Args:
        rows: As :func:`table` (the saturated columns are the raw network's), optionally with
            ``load``: the 1-minute load average at the end of the training, and ``guarded``:
            the final model's :func:`evaluate_controller` behind the wheel-limit guard (u_R
            clamped to the largest feasible speed, so no wheel is ever clipped).
        reference: MPC15's costs.

    Returns:
        The table's Markdown.
    """
    lines = [
        "| algorithm | seed | env steps | wall time | load | paper | held-out (all 60) | eight | circle | random "
        "| paper saturated steps | held-out saturated | held-out limit excess (m/s·s) | ended early "
        "| guarded: paper / held-out |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in sorted(rows, key=lambda r: (r["algo"], r["seed"])):
        r = ratios(row["final"], reference)
        load = f"{row['load']:.1f}" if "load" in row else "-"
        cells = " | ".join(f"{r[key]:.3f}" for key in ("paper", "held_out", "eight", "circle", "random"))
        guarded = "-"
        if "guarded" in row:
            g = ratios(row["guarded"], reference)
            guarded = f"{g['paper']:.3f} / {g['held_out']:.3f}"
        lines.append(
            f"| {row['algo'].upper()} | {row['seed']} | {row['steps']} | {row['wall_time_s']:.0f} s | {load} "
            f"| {cells} | {_raw(row)['paper']['saturated']} | {saturated_fraction(_raw(row)):.1%} "
            f"| {_excess(_raw(row))} | {ended_early(row['final'])} | {guarded} |"
        )
    return "\n".join(lines)


def plot_learning_curves(
    rows: Sequence[Mapping[str, Any]], reference: Mapping[str, Any], filename: str | os.PathLike[str]
) -> None:
    """Paper-scenario cost ratio to MPC15 against env steps: one line per algorithm, its seed band.

    Args:
        rows: As :func:`table`, each with ``curve``: [(steps, paper cost), ...].
        reference: MPC15's costs, with ``constant``.
        filename: The PNG to write.
    """
    import matplotlib  # matplotlib: only the figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only the figure needs it

    fig, ax = plt.subplots(figsize=(7, 4))
    for algo in sorted({row["algo"] for row in rows}):
        curves = [dict(row["curve"]) for row in rows if row["algo"] == algo]
        steps = sorted(set.intersection(*(set(c) for c in curves)))
        values = np.array([[c[s] / reference["paper"]["cost"] for s in steps] for c in curves])
        (line,) = ax.plot(steps, values.mean(axis=0), label=f"{algo.upper()} ({len(curves)} seeds)")
        if len(curves) > 1:
            ax.fill_between(steps, values.min(axis=0), values.max(axis=0), color=line.get_color(), alpha=0.2)
    ax.axhline(1.0, color="k", lw=1, label="MPC15")
    ax.axhline(
        reference["constant"]["paper"]["cost"] / reference["paper"]["cost"],
        color="gray",
        ls="--",
        label="constant u_ref",
    )
    ax.set_xscale("log")  # off-policy budgets are a tenth of PPO's
    ax.set_yscale("log")
    ax.set_xlabel("env steps")
    ax.set_ylabel("paper-scenario cost / MPC15's")
    ax.legend()
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    Path(filename).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(filename, dpi=80)
    plt.close(fig)
