"""The command line of ``evaluate.py``: its options, their checks and the run.

``evaluate.py`` is a thin script that installs the signal handling
(:func:`harness.signals.run_cli`) before it imports this module, so that Ctrl-C or SIGTERM
during the imports of NumPy, CasADi and torch already exits 130 / 143 with one line.

Four reports: Table 1 (the default), the robustness table (``--perturbation``, several
paths, ``--reference``), the sweep (``--sweep``) and the scores (:mod:`harness.scores`:
``--policy``, ``--agent`` or ``--suite``; any agent ranked beside MPC15 within the wheel limit
and raw).  Every ``--policy`` zip and ``--agent`` controller (and the catalogue's policies) is
loaded and tried on the env for one step before the first rollout
(:func:`harness.grid.check_agents`).

Exit status: 0 done; 1 a rollout failed or the Ray cluster could not be reached (nothing
written), or the output folder could not take the files (they are kept in a folder the
message names); 2 bad input (before any rollout, nothing written); 130 on SIGINT (Ctrl-C)
and 143 on SIGTERM (nothing written; the workers and the MPC's compilers are stopped first).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time

from harness import signals
from harness.catalogue import AGENT_CHOICES
from harness.cli import Parser
from harness.files import OutputDir, OutputDirError, PublishError, new_run_id
from harness.grid import RolloutError, check_agents, run_evaluation
from harness.ray_backend import ClusterError
from harness.report import format_table1, write_outputs
from harness.robustness import (
    DEFAULT_SCALES,
    RobustnessConfig,
    build_robustness,
    run_robustness,
    write_sweep,
    write_table,
)
from harness.scores import ScoresConfig, build_scores, run_scores, write_scores
from harness.settings import EvalConfig, EvaluationError, build_config
from harness.suites import SUITE_CHOICES
from omr_gym.paths import PATH_NAMES

__all__ = ["EPILOG", "main", "parse_args", "settings"]

EPILOG = (
    "Exit status: 2 on bad input (options or --out), before any rollout and without writing anything; 1 when "
    "a rollout fails or the Ray cluster cannot be reached (nothing written), or when --out cannot take the files "
    "(a full or vanished disk: they are kept in a folder under $TMPDIR that the message names); 130 on Ctrl-C "
    "(SIGINT) and 143 on SIGTERM, within a second or two, nothing written, the worker processes and the MPC's "
    "compilers stopped first. Robustness: docs/robustness.md; clusters: docs/scaling.md."
)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The options (argparse exits 2 with one line on a malformed command line)."""
    parser = Parser(
        prog="evaluate.py",
        description="Evaluate agents on OMRPathFollow-v0; print Table 1 (ours beside the paper's) and write "
        "table1.md, results.json and figures/ into --out.",
        epilog=EPILOG,
    )
    parser.add_argument(
        "--agents",
        metavar="LIST",
        default=None,
        help=f"comma-separated agents: {AGENT_CHOICES}. NC/VC/VS/TP are the constant u_ref = 0.2 m/s under "
        "saturation none/clip/scale/priority; FS is the largest feasible u_R. Default: "
        "NC,VC,VS,TP25,TP50,MPC3,MPC15,FS, plus PPO and BC when their model files exist; in the default "
        "set MPC/PPO/BC are skipped with a note while agents.mpc / agents.policy are missing",
    )
    parser.add_argument(
        "--path",
        action="append",
        default=None,
        metavar="PATH[,PATH...]",
        help=f"reference path: {', '.join(PATH_NAMES)}, or a waypoint file (CSV or whitespace-separated N x 2 "
        "in m, or a .npy array). The paper's Table 1 values are shown for 'eight' with 60 s episodes only. "
        "Several paths (comma-separated or the option repeated) give the robustness table per path. "
        "Default: eight",
    )
    parser.add_argument(
        "--saturation",
        metavar="STRATEGY",
        default=None,
        help="wheel saturation for the agents whose strategy is a setting (MPC*, FS, PPO, BC): none, clip, "
        "scale, priority or priority:<share in [0, 1]>. NC/VC/VS/TP* are defined by their strategy and "
        "keep it. Default: clip",
    )
    parser.add_argument(
        "--horizon",
        metavar="H[,H...]",
        default="",
        help="extra MPC horizons in steps, comma-separated (e.g. 5,30); adds MPC<h> agents. Default: none",
    )
    parser.add_argument(
        "--seeds",
        metavar="SEEDS",
        default="0",
        help="random initial conditions instead of the paper's start: N (env.reset(seed=0..N-1)), an inclusive "
        "range A-B (7000-7019) or a list a,b,c (3,5,9); each metric is the mean, with the sample std under "
        "<metric>_std. Seeds 0..19 are the project's held-out starts (training resets from 100000 on). "
        "Default: 0 (the paper's start)",
    )
    parser.add_argument(
        "--episode-seconds", metavar="T", type=float, default=60.0, help="episode length in s. Default: 60"
    )
    parser.add_argument(
        "--workers",
        metavar="N",
        type=int,
        default=1,
        help="processes for parallel rollouts (1 = in this process). Default: 1",
    )
    parser.add_argument(
        "--policy",
        action="append",
        default=[],
        metavar="[NAME=]PATH",
        help="a Stable-Baselines3 zip to score (PPO, A2C, SAC, TD3, DDPG; TRPO, TQC, CrossQ, ARS, RecurrentPPO "
        "with sb3-contrib), from a plain model.save() too: its observation variant and action scale are read "
        "off its spaces. NAME is its column (default the file's stem). Repeat for several. Writes the scores "
        "(results.json, scores.md): every agent beside MPC15, ranked within the wheel limit and raw",
    )
    parser.add_argument(
        "--agent",
        action="append",
        default=[],
        metavar="[NAME=]MODULE:CALLABLE",
        help="a Python controller to score: MODULE:CALLABLE names a factory (called with the env if it has a "
        "required positional parameter, else with nothing) returning an object with reset() and "
        "act(obs, info) -> u_R in m/s; the module must be importable (PYTHONPATH), also by the worker "
        "processes. NAME is its column (default the callable's name). Repeat for several. Writes the scores",
    )
    parser.add_argument(
        "--observation",
        metavar="VARIANT",
        default=None,
        help="errors, extended or extended+history: the observation of a --policy zip without the project's "
        "metadata whose spaces do not say it, and the env observation of the --agent controllers. "
        "Default: read off the zip; errors for controllers",
    )
    parser.add_argument(
        "--suite",
        metavar="NAME",
        default=None,
        help=f"score on a named suite of starts instead of --path/--seeds/--perturbation: {SUITE_CHOICES} "
        "(paper: the paper's start; heldout: reset seeds 0..19 on eight, circle and random; mild, realistic, "
        "harsh: the robustness protocol, seeds 0..49 on eight and random on that robot), paired with MPC15 "
        "(or --reference). Writes the scores",
    )
    parser.add_argument(
        "--models",
        metavar="DIR",
        default="models",
        help="folder holding ppo_omr.zip, bc_omr.zip, ppo_dr_omr.zip and ppo_dr_mem_omr.zip (PPO, BC, PPO-DR, "
        "PPO-DR-MEM). Default: models",
    )
    parser.add_argument(
        "--perturbation",
        metavar="PRESET[,PRESET...]",
        default=None,
        help="perturb the robot of every agent (the env option perturbation=, docs/robustness.md): nominal, mild, "
        "realistic or harsh, comma-separated for several. Writes the robustness table (robustness_table.md / "
        ".json): per agent the episode cost on the true state, position MSE, travel, steps with a commanded "
        "wheel over the TRUE limit and the MPC solve times (mean ± std over --seeds), and the episode cost "
        "paired with --reference on the same robot and seeds (mean difference, 95 %% CI, relative %%). With --sweep: "
        "the one preset to scale. Default: Table 1 on the nominal robot (the sweep: realistic, whose scale 2 is "
        "about harsh)",
    )
    parser.add_argument(
        "--perturbation-scale",
        metavar="X",
        type=float,
        default=None,
        help="the env option perturbation_scale (>= 0; 0 = nominal, 2 = twice the ranges) for the robustness "
        "table. Default: 1",
    )
    parser.add_argument(
        "--reference",
        metavar="AGENT",
        default=None,
        help="the reference agent: the robustness table pairs every agent with it on the same robot and seeds "
        "(default MPC15, the nominal-model MPC); the sweep divides every episode cost by its cost at the same "
        "scale and seed (default MPC15-oracle when the catalogue has it, else MPC15)",
    )
    parser.add_argument(
        "--sweep",
        action="store_true",
        help="sweep the perturbation scale of one preset (--perturbation, default realistic) over --scales with "
        "--seeds N >= 2: per agent the cost ratio to --reference and the violation rate, median and 25-75 %% "
        "band over the seeds (robustness_sweep.md / .json, figures/robustness_sweep.png; --out docs updates "
        "docs/figures/robustness_sweep.png)",
    )
    parser.add_argument(
        "--scales",
        metavar="X[,X...]",
        default=None,
        help="the sweep's perturbation scales, comma-separated. Default: 0,0.25,...,2 (9 steps)",
    )
    parser.add_argument(
        "--ray-address",
        metavar="ADDRESS",
        default=None,
        help="run the rollouts on Ray instead of the local process pool: 'auto' (a cluster started on this "
        "machine with `ray start --head`), 'local' (a private instance of --workers CPUs for this run) or a "
        "cluster address host:port. Needs the [cluster] extra (pip install 'omr-gym[cluster]'). The same "
        "seeds give the same numbers. Default: the process pool",
    )
    parser.add_argument("--no-plots", action="store_true", help="skip the figures. Default: figures are written")
    parser.add_argument("--out", metavar="DIR", default="results", help="output folder. Default: results")
    return parser.parse_args(argv)


def _horizons(text: str) -> list[int]:
    try:
        return [int(h) for h in text.split(",") if h.strip()]
    except ValueError:
        raise EvaluationError(f"--horizon must be comma-separated positive integers, got {text!r}") from None


def _paths(values: list[str] | None) -> list[str]:
    names = [p.strip() for v in (values or ["eight"]) for p in v.split(",")]
    if not all(names):
        raise EvaluationError(f"--path has an empty entry, got {','.join(values or [])!r}")
    return list(dict.fromkeys(names))


def _scales(text: str | None) -> list[float]:
    if text is None:
        return list(DEFAULT_SCALES)
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise EvaluationError(f"--scales must be comma-separated non-negative numbers, got {text!r}") from None


def _robustness_mode(args: argparse.Namespace, paths: list[str]) -> bool:
    return (
        args.sweep
        or args.perturbation is not None
        or args.perturbation_scale is not None
        or args.reference is not None
        or len(paths) > 1
    )


def _scores_mode(args: argparse.Namespace) -> bool:
    """The scores, unless a sweep or the robustness table of several presets is asked for."""
    several = args.perturbation is not None and len([p for p in args.perturbation.split(",") if p.strip()]) > 1
    return not args.sweep and (args.suite is not None or (bool(args.policy or args.agent) and not several))


def _check_suite_options(args: argparse.Namespace) -> None:
    if args.suite is None:
        return
    given = [
        option
        for option, value in (
            ("--path", args.path),
            ("--seeds", None if args.seeds == "0" else args.seeds),
            ("--perturbation", args.perturbation),
            ("--perturbation-scale", args.perturbation_scale),
            ("--sweep", args.sweep or None),
            ("--scales", args.scales),
        )
        if value is not None
    ]
    if given:
        raise EvaluationError(f"--suite sets the paths, seeds and robot; do not combine it with {', '.join(given)}")


def settings(args: argparse.Namespace) -> tuple[EvalConfig | RobustnessConfig | ScoresConfig, OutputDir]:
    """The run's settings and its output folder, every option checked before any work.

    Every policy and user controller is also tried on the env for one step
    (:func:`harness.grid.check_agents`), so that a bad one stops the run here.

    Raises:
        EvaluationError: a bad option or agent (one line).
        OutputDirError: an output folder that cannot be written (one line).
    """
    paths = _paths(args.path)
    _check_suite_options(args)
    scores = _scores_mode(args)
    robust = not scores and _robustness_mode(args, paths)
    if args.scales is not None and not args.sweep:
        raise EvaluationError("--scales needs --sweep (the robustness table takes one --perturbation-scale)")
    if args.sweep and args.perturbation_scale is not None:
        raise EvaluationError("--sweep takes its scales from --scales, not --perturbation-scale")
    if args.observation is not None and not (args.policy or args.agent):
        raise EvaluationError("--observation applies to --policy zips and --agent controllers; none is given")
    config = build_config(
        agents=args.agents.split(",") if args.agents is not None else None,
        path=paths[0],
        saturation=args.saturation,
        horizons=_horizons(args.horizon),
        seeds=args.seeds,
        episode_seconds=args.episode_seconds,
        workers=args.workers,
        models_dir=args.models,
        ray_address=args.ray_address,
        # the scores run on one robot, this one; the robustness reports set theirs per cell
        perturbation=(args.perturbation or "nominal") if scores else "nominal",
        perturbation_scale=args.perturbation_scale if scores and args.perturbation_scale is not None else 1.0,
        policies=args.policy,
        controllers=args.agent,
        observation=args.observation,
    )
    out = OutputDir.check(args.out)
    if scores:
        ranked = build_scores(config, args.suite, paths, args.reference)
        check_agents(ranked.grid.cell_config(ranked.grid.paths[0], ranked.grid.conditions[0]))
        return ranked, out
    if not robust:
        check_agents(config)
        return config, out
    presets = args.perturbation or ("realistic" if args.sweep else "nominal")
    scale = 1.0 if args.perturbation_scale is None else args.perturbation_scale
    sweep = _scales(args.scales) if args.sweep else None
    grid = build_robustness(config, paths, presets, scale, args.reference, sweep)
    check_agents(grid.cell_config(grid.paths[0], grid.conditions[0]))
    return grid, out


def _run_robustness(config: RobustnessConfig, out: OutputDir, args: argparse.Namespace, command: str, start: float):
    run = run_robustness(config)
    elapsed, run_id = time.perf_counter() - start, new_run_id()
    if config.sweep:
        return write_sweep(run, out, not args.no_plots, command, elapsed, run_id)
    return write_table(run, out, command, elapsed, run_id)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (the module docstring)."""
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        config, out = settings(args)
    except (EvaluationError, OutputDirError) as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 2
    for note in config.notes if isinstance(config, EvalConfig) else config.base.notes:
        print(f"note: {note}", file=sys.stderr)
    command = shlex.join(["python", "evaluate.py", *(sys.argv[1:] if argv is None else argv)])
    try:
        if isinstance(config, ScoresConfig):
            ranked = run_scores(config)
            tables, files = write_scores(ranked, config, out, command, time.perf_counter() - start, new_run_id())
            print(tables)
        elif isinstance(config, RobustnessConfig):
            tables, files = _run_robustness(config, out, args, command, start)
            print(tables)
        else:
            run = run_evaluation(config)
            print(format_table1(run.entries, config))
            files = write_outputs(
                run,
                config,
                out,
                plots=not args.no_plots,
                command=command,
                elapsed_s=time.perf_counter() - start,
                run_id=new_run_id(),
            )
    except (RolloutError, ClusterError) as exc:
        print(f"evaluate.py: error: {exc}; nothing written", file=sys.stderr)
        return 1
    except PublishError as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt as exc:  # SIGINT or SIGTERM (harness.signals)
        stop = signals.interruption(exc)
        print(f"evaluate.py: {stop.reason}; {stop.note or 'nothing written'}", file=sys.stderr)
        return stop.exit_status
    print(f"wrote {len(files)} files to {args.out}/ in {time.perf_counter() - start:.1f} s", file=sys.stderr)
    return 0
