"""Regenerate the baselines table: PPO and SAC from scratch with the shipped rl-zoo3 recipes.

    python benchmarks/baselines.py                       # 5 seeds of each, the recipes' budgets
    python benchmarks/baselines.py --algos sac --seeds 1 --steps sac=20000
    python benchmarks/baselines.py --no-train            # tabulate what results.json holds
    python benchmarks/baselines.py --no-train --results A/results.json B/results.json  # two streams' runs
    python benchmarks/baselines.py --algos ppo --only-seeds 4000 5000 --out runs/baselines-ppo-45  # a second stream
    python benchmarks/baselines.py --algos ppo_feasible_vf256 --select validation  # rate each run's validated choice

Writes ``<out>/results.json`` (kept between calls: runs already there are not repeated),
``docs/figures/baselines_learning_curves.png`` and the tables' Markdown on stdout (paste them
into docs/baselines.md, which says how they were made): the controllers ranked within the
wheel limit (a model that saturated a wheel scored by its guarded evaluation) and raw, then
the summary and the per-seed table.  MPC15's episode costs are cached in
``<out>/mpc15.json``.  One training at a time; see harness/baselines.py.  Two streams side by
side (``--out A`` and ``--out B``, each with its own ``results.json``) are tabulated together
with ``--no-train --results A/results.json B/results.json`` (:func:`harness.baselines.merge_results`).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.cli import Parser, non_negative_int, positive_int  # noqa: E402
from harness.signals import run_cli  # noqa: E402  the standard library only: installed before the heavy imports


def _digest(algo: str, args: argparse.Namespace) -> str:
    """The recipe's and the validation's fingerprint: runs of another recipe or protocol are not reused."""
    from omr_gym.hyperparams import recipe

    protocol = f"evaluations={args.evaluations},episodes={args.eval_episodes}".encode()
    return hashlib.sha256(recipe(algo).read_bytes() + protocol).hexdigest()[:12]


def _select(folder: str | os.PathLike[str], guard: bool) -> dict:
    """The run's model with the lowest validation cost, evaluated as the tables rate a model.

    ``validation``: each candidate's (env steps, zip, mean validation cost); ``model``: the one
    chosen; ``final`` / ``guarded`` (/ ``raw`` behind the guard): its evaluations on the paper
    scenario and the held-out starts; ``validation_s``: the wall time of it all.
    """
    import time

    from harness.baselines import evaluate_controller, select_on_validation, validation_costs
    from harness.zoo import load_agent

    start = time.perf_counter()
    costs = validation_costs(folder, guard=guard)
    model = Path(folder) / select_on_validation(costs)
    final = evaluate_controller(load_agent(model, guard=guard))
    out = {"validation": [list(c) for c in costs], "model": model.name, "final": final}
    out["guarded"] = final if guard else evaluate_controller(load_agent(model, guard=True))
    if guard:
        out["raw"] = evaluate_controller(load_agent(model, guard=False))
    out["validation_s"] = time.perf_counter() - start
    return out


def main(argv: list[str] | None = None) -> int:
    """Train what is missing, evaluate it, print the table and draw the learning curves.

    Run under :func:`harness.signals.run_cli`: SIGINT or SIGTERM stops the training in
    progress (its process group, :func:`harness.baselines.run_tied`) and exits 130 / 143;
    what results.json holds is the runs finished before.
    """
    # NumPy, Gymnasium, SB3: imported after the signal handling is installed
    from harness.baselines import (
        EVAL_EPISODES,
        EVALUATIONS,
        cached_mpc_reference,
        checkpoints,
        evaluate_controller,
        merge_results,
        plot_learning_curves,
        ranking_table,
        seed_table,
        selected_model,
        table,
        train,
        train_seed,
        validated_rows,
    )
    from harness.zoo import load_agent, recipe_hyperparams, trains_behind_guard
    from omr_gym.hyperparams import recipes

    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--algos",
        nargs="+",
        default=["ppo", "sac"],
        choices=recipes(),
        metavar="RECIPE",
        help=f"recipes to run, by name (omr_gym/hyperparams/<name>.yml): {', '.join(recipes())}",
    )
    parser.add_argument(
        "--seeds", type=positive_int, default=5, help="seed indices 0..n-1 (rl-zoo3 seeds 1000, 2000, ...)"
    )
    parser.add_argument(
        "--only-seeds",
        nargs="+",
        type=non_negative_int,
        default=None,
        metavar="SEED",
        help="rl-zoo3 seeds to run instead of the first --seeds (e.g. 4000 5000: another training stream beside one "
        "running 1000-3000, into its own --out; --results tabulates them together)",
    )
    parser.add_argument("--steps", nargs="*", default=[], help="algo=steps overrides of the recipes' n_timesteps")
    parser.add_argument("--points", type=positive_int, default=6, help="checkpoints on the learning curve")
    parser.add_argument("--out", type=Path, default=ROOT / "runs" / "baselines")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "baselines_learning_curves.png")
    parser.add_argument("--no-train", action="store_true", help="only tabulate the runs already in results.json")
    parser.add_argument(
        "--results",
        nargs="+",
        type=Path,
        default=None,
        metavar="FILE",
        help="with --no-train: tabulate the runs of these results files (merged) instead of <out>/results.json",
    )
    parser.add_argument(
        "--evaluations",
        type=non_negative_int,
        default=0,
        help=f"validations per run, the table then evaluates the best (0: none, the last model; e.g. {EVALUATIONS})",
    )
    parser.add_argument("--eval-episodes", type=positive_int, default=EVAL_EPISODES, help="episodes per validation")
    parser.add_argument(
        "--select",
        choices=["last", "validation"],
        default="last",
        help="the model the tables rate: the last one (or rl-zoo3's best with --evaluations), or the checkpoint "
        "or last model with the lowest cost on the validation starts (harness.baselines.validation_costs: the "
        "held-out suite's paths with reset seeds 400000-400019); a run already trained is validated, not retrained",
    )
    args = parser.parse_args(argv)
    if args.select == "validation" and args.evaluations:
        parser.error("--select validation chooses among the checkpoints itself: it does not take --evaluations")
    if args.results is not None and not args.no_train:
        parser.error("--results reads results files for the table only: it needs --no-train")
    if args.seeds < 1:
        parser.error(f"--seeds must be a positive integer, got {args.seeds}")
    bad = [seed for seed in args.only_seeds or [] if seed < train_seed(0) or train_seed(seed // 1000 - 1) != seed]
    if bad:
        parser.error(f"--only-seeds takes the table's rl-zoo3 seeds (1000, 2000, ...), got {bad[0]}")
    seeds = args.only_seeds if args.only_seeds is not None else [train_seed(index) for index in range(args.seeds)]
    try:
        merged = merge_results(args.results) if args.results is not None else None
    except ValueError as error:
        parser.error(str(error))

    budgets = {algo: int(float(recipe_hyperparams(algo)["n_timesteps"])) for algo in args.algos}
    budgets.update({k: int(v) for k, v in (item.split("=") for item in args.steps)})
    reference = cached_mpc_reference(args.out / "mpc15.json")
    store = args.out / "results.json"
    rows = merged if merged is not None else json.loads(store.read_text()) if store.is_file() else []
    select = args.select == "validation"
    for algo in args.algos:
        digest = _digest(algo, args)  # a changed recipe or validation trains again
        for seed in seeds:
            steps = budgets[algo]
            done = [r for r in rows if r["algo"] == algo and r["seed"] == seed and r["steps"] == steps
                    and r.get("recipe") == digest]  # fmt: skip
            if done and select and "selected" not in done[0]:
                if args.no_train:
                    print(f"not validated: {algo} seed {seed} for {steps} steps", flush=True)
                    continue
                print(f"validating {algo} seed {seed}", flush=True)
                done[0]["selected"] = _select(done[0]["folder"], done[0]["guard"])
                store.write_text(json.dumps(rows, indent=1))
            if done:
                continue
            if args.no_train:
                print(f"missing: {algo} seed {seed} for {steps} steps", flush=True)
                continue
            print(f"training {algo} seed {seed} for {steps} steps", flush=True)
            run = train(
                algo,
                seed,
                steps,
                args.out / f"{algo}_s{seed}_n{steps}_{digest}",
                save_freq=max(1, steps // args.points),
                eval_freq=max(1, steps // args.evaluations) if args.evaluations > 0 else -1,
                eval_episodes=args.eval_episodes,
            )
            load = os.getloadavg()[0]  # the machine's load at the end of the training
            guard = trains_behind_guard(algo)  # a policy trained behind the guard acts behind it
            curve = [
                (n, evaluate_controller(load_agent(z, guard=guard), held_out=False)["paper"]["cost"])
                for n, z in checkpoints(run.folder)
            ]
            last = evaluate_controller(load_agent(run.folder, guard=guard))
            curve.append((steps, last["paper"]["cost"]))
            model = selected_model(run.folder)
            final = evaluate_controller(load_agent(model, guard=guard)) if model.name == "best_model.zip" else last
            # Behind the guard: what the clipped wheels are worth; the raw network: its steps over the limit.
            guarded = final if guard else evaluate_controller(load_agent(model, guard=True))
            extra = {"raw": evaluate_controller(load_agent(model, guard=False))} if guard else {}
            rows.append({"algo": algo, "seed": seed, "steps": steps, "wall_time_s": run.wall_time_s, "load": load,
                         "cpu_time_s": run.cpu_time_s,
                         "recipe": digest, "curve": curve, "final": final, "last": last, "guarded": guarded,
                         "guard": guard, **extra, "model": model.name, "folder": str(run.folder)})  # fmt: skip
            if select:
                rows[-1]["selected"] = _select(run.folder, guard)
            store.write_text(json.dumps(rows, indent=1))
    digests = {algo: _digest(algo, args) for algo in args.algos}
    selected = [
        r for r in rows
        if r["algo"] in args.algos and r["steps"] == budgets[r["algo"]] and r.get("recipe") == digests[r["algo"]]
    ]  # fmt: skip
    if select:  # the tables rate each run's model chosen on the validation starts
        selected = validated_rows(selected)
    print("Within the wheel limit:\n")
    print(ranking_table(selected, reference, within_limit=True))
    print("\nRaw:\n")
    print(ranking_table(selected, reference, within_limit=False))
    print()
    print(table(selected, reference))
    print()
    print(seed_table(selected, reference))
    plot_learning_curves(selected, reference, args.figure)
    return 0


if __name__ == "__main__":
    run_cli("baselines.py", main)
