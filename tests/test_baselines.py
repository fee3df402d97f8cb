"""harness.baselines: which model a run's table row evaluates, the cost ratios and the table's columns."""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from harness.baselines import (
    ended_early,
    episodes,
    merge_results,
    ranking_table,
    ratios,
    seed_table,
    selected_model,
    table,
    train_seed,
)


def test_selected_model_is_the_validated_best_when_there_is_one(tmp_path):
    (tmp_path / "OMRPathFollow-v0.zip").write_bytes(b"last")
    assert selected_model(tmp_path) == tmp_path / "OMRPathFollow-v0.zip"
    (tmp_path / "best_model.zip").write_bytes(b"best")
    assert selected_model(tmp_path) == tmp_path / "best_model.zip"


def test_held_out_ratio_is_the_ratio_of_mean_costs():
    reference = {"paper": {"cost": 10.0}, "held_out": {"eight": {"cost": [1.0, 3.0]}, "circle": {"cost": [2.0, 2.0]}}}
    result = {"paper": {"cost": 12.0}, "held_out": {"eight": {"cost": [1.0, 5.0]}, "circle": {"cost": [2.0, 2.0]}}}
    r = ratios(result, reference)
    assert r["paper"] == pytest.approx(1.2)
    assert r["eight"] == pytest.approx(1.5) and r["circle"] == pytest.approx(1.0)
    assert r["held_out"] == pytest.approx(10.0 / 8.0)  # pooled over all starts, not a mean of ratios


def test_training_seeds_are_far_from_the_held_out_reset_seeds():
    assert [train_seed(i) for i in range(3)] == [1000, 2000, 3000]


def _result(paper_cost, eight_costs, ends=None, paper_end=None):
    """An evaluate_controller result: the eight as given, the circle and random curves at cost 1, no early end."""
    n = len(eight_costs)
    held_out = {path: {"cost": [1.0] * n, "saturated": [0] * n, "end": [None] * n} for path in ("circle", "random")}
    held_out["eight"] = {"cost": eight_costs, "saturated": [0] * n, "end": ends or [None] * n}
    return {"paper": {"cost": paper_cost, "saturated": 3, "end": paper_end}, "held_out": held_out}


def test_ended_early_counts_the_episodes_that_left_the_path():
    assert ended_early(_result(1.0, [1.0, 2.0])) == 0
    assert ended_early(_result(1.0, [1.0, 2.0, 3.0], ends=[None, "off path", "off path"])) == 2
    assert ended_early(_result(1.0, [1.0], paper_end="off path")) == 1
    legacy = {"paper": {"cost": 1.0}, "held_out": {"eight": {"cost": [1.0]}}}  # rows written before "end"
    assert ended_early(legacy) == 0


def test_tables_show_early_ends_and_the_guarded_ratios():
    reference = _result(10.0, [2.0, 2.0])
    reference["constant"] = _result(12.0, [3.0, 3.0])
    row = {"algo": "ppo", "seed": 1000, "steps": 100, "wall_time_s": 5.0, "load": 1.0,
           "final": _result(9.0, [1.0, 3.0], ends=[None, "off path"]),
           "guarded": _result(11.0, [2.0, 4.0])}  # fmt: skip
    per_seed = seed_table([row], reference).splitlines()[-1].split(" | ")
    # One early end; guarded: paper 11/10, held-out (6 + 2 + 2) / (4 + 2 + 2).
    assert per_seed[-2:] == ["1", "1.100 / 1.250 |"]
    assert per_seed[5] == "0.900"  # the raw network's paper ratio
    summary = table([row], reference).splitlines()[-1]
    assert episodes(row["final"]) == 7  # the paper scenario and 2 starts on each of 3 paths
    assert summary.endswith("| 1 of 7 |")
    without = {k: v for k, v in row.items() if k != "guarded"}  # a row from before the guarded column
    assert seed_table([without], reference).splitlines()[-1].endswith("| 1 | - |")


def _ranks(text: str) -> list[tuple[str, str]]:
    """(rank, controller) of each row of a ranking table."""
    return [tuple(line.split(" | ")[:2]) for line in text.splitlines() if line.startswith("| ") and "---" not in line][
        1:
    ]


def test_the_ranking_puts_a_model_that_clips_the_wheels_behind_the_guard():
    reference = _result(10.0, [2.0, 2.0])  # held-out: 2 + 2 + 4 x 1 = 8
    reference["constant"] = _result(12.0, [3.0, 3.0])
    reference["constant_guarded"] = _result(13.0, [3.5, 3.5])
    clipping = _result(9.0, [1.0, 1.0])  # 0.75 x MPC15 raw, with 3 saturated steps on the paper scenario
    clipping["held_out"]["eight"]["excess"] = [0.01, 0.03]
    for path in ("circle", "random"):
        clipping["held_out"][path]["excess"] = [0.0, 0.0]
    within = _result(10.5, [2.0, 2.2])
    within["paper"]["saturated"] = 0  # never over the limit: ranked as it acts
    rows = [
        {"algo": "ppo", "seed": 1000, "final": clipping, "guarded": _result(11.0, [3.0, 3.0])},  # 1.25 guarded
        {"algo": "sac", "seed": 1000, "final": within},  # (4.2 + 4) / 8 = 1.025
    ]
    assert _ranks(ranking_table(rows, reference, within_limit=False)) == [
        ("| 1", "PPO"), ("| 2", "MPC15"), ("| 3", "SAC"), ("| 4", "constant u_ref"),
    ]  # fmt: skip
    table_within = ranking_table(rows, reference, within_limit=True)
    assert _ranks(table_within) == [
        ("| 1", "MPC15"), ("| 2", "SAC"), ("| 3", "PPO (guarded)"), ("| 4", "constant u_ref (guarded)"),
    ]  # fmt: skip
    assert table_within.startswith("Within the wheel limit: an agent that commanded a wheel over the limit")
    raw_ppo = next(line for line in ranking_table(rows, reference, False).splitlines() if "| PPO |" in line)
    assert raw_ppo.split(" | ")[-2] == f"{0.04 / 6:.4f}"  # the mean held-out limit excess, m/s x s
    unrecorded = [{**rows[0], "guarded": None}]
    del unrecorded[0]["guarded"]
    assert ranking_table(unrecorded, reference, True).endswith("Not ranked (no guarded evaluation recorded): PPO.")


def test_a_row_rated_behind_the_guard_shows_its_raw_networks_steps_over_the_limit():
    reference = _result(10.0, [2.0, 2.0])
    reference["constant"] = _result(12.0, [3.0, 3.0])
    guarded = _result(9.5, [2.0, 2.0])
    guarded["paper"]["saturated"] = 0  # behind the guard no wheel is over the limit
    raw = _result(9.0, [2.0, 2.0])
    raw["held_out"]["circle"]["saturated"] = [600, 0]  # 600 of the 6 x 1200 held-out steps
    row = {"algo": "ppo_guarded", "seed": 1000, "steps": 100, "wall_time_s": 5.0,
           "final": guarded, "guarded": guarded, "raw": raw}  # fmt: skip
    per_seed = seed_table([row], reference).splitlines()[-1].split(" | ")
    assert per_seed[0] == "| PPO_GUARDED" and per_seed[5] == "0.950"  # rated behind the guard
    assert per_seed[10:12] == ["3", "8.3%"]  # the raw network's paper steps and held-out share
    summary = table([row], reference).splitlines()[-1].split(" | ")
    assert summary[4] == "0.950" and summary[9:11] == ["3", "8.3%"]


class _ErrorsObservingAgent:
    """Drives at u_ref and records the observation sizes it was given."""

    env_observation = "errors"

    def __init__(self):
        self.sizes = set()

    def reset(self):
        pass

    def act(self, observation, info):
        self.sizes.add(len(observation))
        return 0.2


def test_the_evaluation_gives_an_agent_the_observation_it_asks_for():
    from harness.baselines import evaluate_controller

    agent = _ErrorsObservingAgent()
    result = evaluate_controller(agent, paths=("circle",), seeds=(0,))
    assert agent.sizes == {3}  # (x_e, y_e, theta_e), not the extended observation's 10 values
    assert result["paper"]["cost"] > 0 and len(result["held_out"]["circle"]["cost"]) == 1


# ------------------------------------------------------------- two streams' results files, one table
ROOT = Path(__file__).resolve().parents[1]


def test_merge_results_concatenates_the_files_and_keeps_the_later_of_a_repeated_run(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    first = {"algo": "ppo", "seed": 1000, "steps": 100, "recipe": "x", "tag": "first"}
    a.write_text(json.dumps([first, {"algo": "ppo", "seed": 2000, "steps": 100, "recipe": "x"}]))
    again = {**first, "tag": "again"}
    b.write_text(json.dumps([{"algo": "sac", "seed": 1000, "steps": 50, "recipe": "y"}, again]))
    rows = merge_results([a, b])
    assert [(r["algo"], r["seed"]) for r in rows] == [("ppo", 1000), ("ppo", 2000), ("sac", 1000)]
    assert rows[0]["tag"] == "again"  # the later run, in the earlier's place
    other_recipe = {**first, "recipe": "z"}  # another recipe's run of the same seed is another run
    b.write_text(json.dumps([other_recipe]))
    assert len(merge_results([a, b])) == 3
    with pytest.raises(ValueError, match=r"^results file '.*none.json': "):
        merge_results([a, tmp_path / "none.json"])
    b.write_text(json.dumps({"algo": "ppo"}))
    with pytest.raises(ValueError, match=r"is not a list of runs with 'algo' and 'seed'$"):
        merge_results([a, b])


def _digest(algo: str) -> str:
    """benchmarks/baselines.py's recipe digest of ``algo`` at its default validation settings."""
    spec = importlib.util.spec_from_file_location("baselines_script", ROOT / "benchmarks" / "baselines.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module._digest(algo, argparse.Namespace(evaluations=0, eval_episodes=20))


def _script(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "baselines.py"), *args],
        capture_output=True, text=True, timeout=300, cwd=cwd,
    )  # fmt: skip


def test_the_script_tabulates_the_runs_of_several_results_files_without_training(tmp_path):
    reference = _result(10.0, [2.0, 2.0])
    reference["constant"] = _result(12.0, [3.0, 3.0])
    reference["constant_guarded"] = _result(13.0, [3.5, 3.5])
    out = tmp_path / "out"
    out.mkdir()
    (out / "mpc15.json").write_text(json.dumps(reference))  # the cache: no MPC is solved

    def run(algo, seed, paper):
        return {"algo": algo, "seed": seed, "steps": 100, "recipe": _digest(algo), "wall_time_s": 7.0, "load": 2.0,
                "final": _result(paper, [2.0, 2.0]), "guarded": _result(paper + 1.0, [2.0, 2.0]),
                "curve": [[50, paper], [100, paper]]}  # fmt: skip

    ppo, sac = tmp_path / "ppo.json", tmp_path / "sac.json"
    ppo.write_text(json.dumps([run("ppo", 1000, 9.0), run("ppo", 2000, 11.0)]))
    sac.write_text(json.dumps([run("sac", 1000, 8.0), {**run("sac", 2000, 99.0), "recipe": "another"}]))
    common = ["--no-train", "--algos", "ppo", "sac", "--seeds", "2", "--steps", "ppo=100", "sac=100",
              "--out", str(out), "--figure", str(tmp_path / "curves.png")]  # fmt: skip
    done = _script(*common, "--results", str(ppo), str(sac), cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    cells = [line.split(" | ") for line in done.stdout.splitlines() if line.startswith(("| PPO |", "| SAC |"))]
    seeds = [c[:2] for c in cells if c[1].isdigit()]  # the per-seed table
    assert seeds == [["| PPO", "1000"], ["| PPO", "2000"], ["| SAC", "1000"]]  # the other recipe's run is left out
    assert "missing: sac seed 2000 for 100 steps" in done.stdout
    # The summary: the mean ± std of the paper ratio over the seeds of both files.
    assert "| PPO | 2 (1000, 2000) | 100 | 7 ± 0 s | 1.000 ± 0.100 |" in done.stdout
    # Rated on the validation starts' choice: a run not validated yet is named, not rated.
    validated = _script(*common, "--results", str(ppo), str(sac), "--select", "validation", cwd=tmp_path)
    assert validated.returncode == 0, validated.stderr
    assert "not validated: ppo seed 1000 for 100 steps" in validated.stdout
    assert not [line for line in validated.stdout.splitlines() if line.startswith("| PPO | 1000")]
    assert (tmp_path / "curves.png").is_file() and not (out / "results.json").exists()  # nothing written
    only = _script(*common, "--only-seeds", "2000", "3000", "--results", str(ppo), str(sac), cwd=tmp_path)
    assert only.returncode == 0, only.stderr
    assert [line for line in only.stdout.splitlines() if line.startswith("missing:")] == [
        "missing: ppo seed 3000 for 100 steps",  # only the seeds asked for are looked for
        "missing: sac seed 2000 for 100 steps",
        "missing: sac seed 3000 for 100 steps",
    ]
    for args, message in (
        (["--results", str(ppo)], "--results reads results files for the table only: it needs --no-train"),
        (["--no-train", "--results", str(tmp_path / "none.json")], "results file"),
        (["--no-train", "--seeds", "0"], "argument --seeds: must be a positive integer, got '0'"),
        (
            ["--no-train", "--only-seeds", "1500"],
            "--only-seeds takes the table's rl-zoo3 seeds (1000, 2000, ...), got 1500",
        ),
        (["--no-train", "--only-seeds", "0"], "got 0"),
        (["--select", "validation", "--evaluations", "3"], "--select validation chooses among the checkpoints"),
    ):
        refused = _script(*args, "--out", str(out), cwd=tmp_path)
        assert refused.returncode == 2 and message in refused.stderr, refused.stderr


# ------------------------------------------------------------------ checkpoint selection on the validation starts
def test_the_validation_starts_are_the_held_out_suites_with_other_seeds():
    from harness.baselines import VALIDATION_SEEDS
    from harness.suites import HELD_OUT_SEEDS, SUITES

    assert len(VALIDATION_SEEDS) == len(HELD_OUT_SEEDS) == 20
    evaluated = {seed for s in SUITES.values() for seed in s.seeds}
    assert not evaluated & set(VALIDATION_SEEDS)
    assert not {train_seed(i) + k for i in range(5) for k in range(16)} & set(VALIDATION_SEEDS)


def test_selection_takes_the_lowest_validation_cost_and_the_later_model_of_a_tie():
    from harness.baselines import select_on_validation

    costs = [(400, "rl_model_400_steps.zip", 3.0), (800, "rl_model_800_steps.zip", 2.0), (800, "last.zip", 2.5)]
    assert select_on_validation(costs) == "rl_model_800_steps.zip"
    assert select_on_validation([*costs[:2], (800, "last.zip", 2.0)]) == "last.zip"
    with pytest.raises(ValueError, match="no validated model"):
        select_on_validation([])


def test_validation_costs_rate_every_checkpoint_and_the_last_model_on_the_validation_starts(tmp_path):
    import gymnasium as gym
    import numpy as np

    from harness.baselines import select_on_validation, validation_costs
    from harness.zoo import load_agent, run_directory, untrained_model
    from omr_gym import ENV_ID, rollout

    run = None
    for k, name in enumerate(["rl_model_100_steps.zip", "rl_model_200_steps.zip", f"{ENV_ID}.zip"]):
        model = untrained_model("ppo", seed=k, log_folder=tmp_path)  # three different untrained policies
        run = run or run_directory(tmp_path, "ppo")
        model.save(run / name)
    costs = validation_costs(run, paths=("circle",), seeds=(400_000, 400_001))
    assert [(n, name) for n, name, _ in costs] == [
        (100, "rl_model_100_steps.zip"),
        (200, "rl_model_200_steps.zip"),
        (200, f"{ENV_ID}.zip"),  # the last model, at the last checkpoint's steps
    ]
    env = gym.make(ENV_ID, path="circle", observation="extended")
    for _, name, cost in costs:  # each: the mean cost of its episodes from those starts
        agent = load_agent(run / name)
        expected = np.mean([rollout(env, agent, seed=seed).cost for seed in (400_000, 400_001)])
        assert cost == pytest.approx(expected, rel=1e-9)
    assert len({round(c, 6) for _, _, c in costs}) == 3  # the three policies differ
    assert select_on_validation(costs) == min(costs, key=lambda c: c[2])[1]


def test_validated_rows_rate_the_chosen_model_and_leave_out_the_rest():
    from harness.baselines import validated_rows

    chosen = {"model": "rl_model_400_steps.zip", "final": _result(9.0, [1.0]), "guarded": _result(9.5, [1.0])}
    rows = [
        {"algo": "ppo", "seed": 1000, "model": "last.zip", "final": _result(11.0, [2.0]), "selected": chosen},
        {"algo": "ppo", "seed": 2000, "model": "last.zip", "final": _result(12.0, [2.0])},
    ]
    (row,) = validated_rows(rows)
    assert row["seed"] == 1000 and row["model"] == "rl_model_400_steps.zip"
    assert row["final"]["paper"]["cost"] == 9.0 and row["guarded"]["paper"]["cost"] == 9.5
    assert rows[0]["final"]["paper"]["cost"] == 11.0  # the stored row is unchanged
