"""Evaluate forward-velocity agents on OMRPathFollow-v0 and reproduce the paper's Table 1.

    python evaluate.py                       # the paper's scenario, all agents, results/
    python evaluate.py --agents NC,VC --episode-seconds 10 --no-plots --out /tmp/quick
    python evaluate.py --path circle --seeds 10 --workers 2

The library code is omr_gym.evaluation (runs, Table 1, JSON) and omr_gym.plotting (figures).
"""

from __future__ import annotations

import argparse
import shlex
import sys

from omr_gym.evaluation import (
    AGENT_CHOICES,
    EvaluationError,
    Timer,
    build_config,
    format_table1,
    run_evaluation,
    write_outputs,
)
from omr_gym.paths import PATH_NAMES


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Evaluate agents on OMRPathFollow-v0; print Table 1 (ours beside the paper's) and write "
                    "table1.md, results.json and figures.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--agents", default=None,
        help=f"comma-separated agents: {AGENT_CHOICES}. Default: NC,VC,VS,TP25,TP50,MPC3,MPC15,FS plus PPO/BC "
             "when their model files exist (MPC/PPO/BC are skipped with a note while their modules are missing)")
    parser.add_argument(
        "--path", default="eight",
        help=f"reference path: {', '.join(PATH_NAMES)}, or a waypoint file (CSV/whitespace N x 2 in m, or .npy). "
             "Table 1's paper values are shown for 'eight' only")
    parser.add_argument(
        "--saturation", default=None,
        help="wheel saturation for the agents whose strategy is a setting (MPC*, FS, PPO, BC; default clip): "
             "none, clip, scale, priority or priority:<share>. NC/VC/VS/TP* are defined by their strategy "
             "and keep it")
    parser.add_argument("--horizon", default="", help="extra MPC horizons in steps, comma-separated (e.g. 5,30): "
                                                      "adds MPC<h> agents")
    parser.add_argument("--seeds", type=int, default=0,
                        help="N > 0: N random initial conditions (env.reset(seed=0..N-1)) instead of the paper's "
                             "start; metrics are means with <metric>_std")
    parser.add_argument("--episode-seconds", type=float, default=60.0, help="episode length in s")
    parser.add_argument("--workers", type=int, default=1, help="processes for parallel rollouts")
    parser.add_argument("--models", default="models", help="folder holding ppo_omr.zip and bc_omr.zip")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--out", default="results", help="output folder")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    timer = Timer()
    try:
        try:
            horizons = [int(h) for h in args.horizon.split(",") if h.strip()]
        except ValueError:
            raise EvaluationError(
                f"--horizon must be comma-separated positive integers, got {args.horizon!r}") from None
        config = build_config(
            agents=args.agents.split(",") if args.agents is not None else None,
            path=args.path,
            saturation=args.saturation,
            horizons=horizons,
            seeds=args.seeds,
            episode_seconds=args.episode_seconds,
            workers=args.workers,
            models_dir=args.models,
        )
    except EvaluationError as exc:
        print(f"evaluate.py: error: {exc}", file=sys.stderr)
        return 2
    for note in config.notes:
        print(f"note: {note}", file=sys.stderr)
    run = run_evaluation(config)
    command = shlex.join(["python", "evaluate.py", *(sys.argv[1:] if argv is None else argv)])
    print(format_table1(run["entries"], config))
    files = write_outputs(run, config, args.out, plots=not args.no_plots, command=command,
                          elapsed_s=timer.elapsed())
    print(f"wrote {len(files)} files to {args.out}/ in {timer.elapsed():.1f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
