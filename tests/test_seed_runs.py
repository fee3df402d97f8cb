"""harness.seed_runs and benchmarks/robust_policy.py: training seeds of one agent on the same starts.

Synthetic episode costs for the statistics and the report (no training, no MPC); two episodes of
the shipped PPO-DR for what each guard does.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rliable", reason="the stats extra is not installed (pip install -e .[stats])")

from harness.robustness import paired_difference
from harness.seed_runs import held_out, per_seed, ratio_matrices, rliable_table, spread

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "models" / "ppo_dr_omr.zip"
PATHS = ("eight", "random")
STARTS = 8


def _costs(rng: np.random.Generator, scale: float = 1.0) -> dict[str, list[float]]:
    return {p: list(scale * rng.uniform(3.0, 9.0, STARTS)) for p in PATHS}


def test_per_seed_pairs_each_run_with_the_reference_on_the_same_starts():
    rng = np.random.default_rng(0)
    reference = _costs(rng)
    runs = {
        f"seed {k}": {p: list(np.asarray(reference[p]) * rng.uniform(0.9, 1.0, STARTS)) for p in PATHS}
        for k in range(3)
    }
    out = per_seed(runs, reference, PATHS)
    for run, costs in runs.items():
        for p in PATHS:
            assert out[run][p]["paired"] == paired_difference(costs[p], reference[p])
            assert out[run][p]["mean"] == pytest.approx(np.mean(costs[p]))
            assert out[run][p]["ratio"] == pytest.approx(np.mean(costs[p]) / np.mean(reference[p]))
            assert out[run][p]["ratio"] < 1.0  # every episode cheaper than the reference's
    with pytest.raises(ValueError, match="at least one run"):
        per_seed({}, reference, PATHS)
    with pytest.raises(ValueError, match="path 'random' missing"):
        per_seed({"seed 0": {"eight": reference["eight"]}}, reference, PATHS)
    with pytest.raises(ValueError, match="has 2 episodes, the reference 8"):
        per_seed({"seed 0": {p: [1.0, 2.0] for p in PATHS}}, reference, PATHS)


def test_spread_is_the_mean_sample_std_and_range_over_the_seeds():
    s = spread([1.0, 2.0, 4.0])
    assert s == {
        "n": 3,
        "mean": pytest.approx(7 / 3),
        "std": pytest.approx(np.std([1, 2, 4], ddof=1)),
        "min": 1.0,
        "max": 4.0,
    }
    assert spread([5.0])["std"] == 0.0
    with pytest.raises(ValueError, match="non-empty"):
        spread([])


def test_ratio_matrices_divide_each_episode_by_the_reference_path_after_path():
    rng = np.random.default_rng(1)
    reference = _costs(rng)
    runs = [_costs(rng), _costs(rng)]
    matrix = ratio_matrices({"A": runs}, reference, PATHS)["A"]
    expected = [np.concatenate([np.asarray(r[p]) / np.asarray(reference[p]) for p in PATHS]) for r in runs]
    np.testing.assert_allclose(matrix, expected, rtol=1e-12)
    assert held_out({"eight": [1, 2]}) == {"held_out": {"eight": {"cost": [1.0, 2.0]}}}


def test_rliable_table_gives_the_iqm_and_intervals_over_the_runs():
    rng = np.random.default_rng(2)
    reference = _costs(rng)
    seeded = [{p: list(np.asarray(reference[p]) * rng.uniform(0.8, 1.2, STARTS)) for p in PATHS} for _ in range(5)]
    table = rliable_table({"seeded": seeded, "one run": [seeded[0]]}, reference, PATHS, reps=200)
    scores = np.sort(ratio_matrices({"s": seeded}, reference, PATHS)["s"].ravel())
    quarter = scores.size // 4
    iqm = table["seeded"]["IQM"]
    assert iqm["point"] == pytest.approx(scores[quarter : scores.size - quarter].mean())
    assert iqm["ci95"][0] < iqm["point"] < iqm["ci95"][1]  # five runs: something to resample
    assert (table["seeded"]["runs"], table["seeded"]["episodes"]) == (5, 2 * STARTS)
    one = table["one run"]["mean"]
    assert one["ci95"][0] == pytest.approx(one["point"]) and one["ci95"][1] == pytest.approx(one["point"])


# --------------------------------------------------------------------------- the benchmark
def _script():
    spec = importlib.util.spec_from_file_location("robust_policy", ROOT / "benchmarks" / "robust_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _record(cost: float, violations: int = 0, known: int = 0) -> dict:
    return {
        "cost": cost,
        "violations": violations,
        "limit_excess": 0.001 * violations,
        "known_limit_steps": known,
        "steps": 1200,
        "end_reason": None,
    }


def _key(who: str, digest: str, label: str, seed: int) -> str:
    return f"{who}|{digest}|{label}|{seed}"


def _episodes() -> tuple[dict, list[tuple[str, str]], list[str]]:
    """Two seeds of a policy, MPC15, the oracle and VC, on two starts of one path, with known costs."""
    episodes = {}
    for s in range(2):
        episodes[_key("mpc15", "", "eight", s)] = _record(10.0 + s, violations=700)
        episodes[_key("mpc15-oracle", "", "eight", s)] = _record(8.0 + s, violations=70, known=3)
        episodes[_key("vc", "", "eight", s)] = _record(9.0 + s, violations=10, known=12)
        episodes[_key("vc+guard", "", "eight", s)] = _record(10.5 + s, violations=9)
        for k, (digest, factor) in enumerate((("d0", 0.90), ("d1", 0.94))):
            episodes[_key("raw", digest, "eight", s)] = _record(factor * (10.0 + s) - 0.1 * k, violations=300, known=5)
            episodes[_key("shipped", digest, "eight", s)] = _record(factor * (10.0 + s), violations=290)
            episodes[_key("plant:0", digest, "eight", s)] = _record(factor * (10.0 + s) + 0.5, violations=80)
    agents = ["mpc15", "mpc15-oracle", "vc", "vc+guard", "raw", "shipped", "plant:0"]
    return episodes, [("seed 0", "d0"), ("seed 1", "d1")], agents


def _section(md: list[str], heading: str) -> list[str]:
    start = md.index(f"{heading}:") + 2
    end = md.index("", start)
    return md[start + 2 : end]


def test_the_report_ranks_within_the_limit_behind_the_guards_and_raw_as_they_act():
    script = _script()
    episodes, models, agents = _episodes()
    md, summary = script.report(episodes, models, agents, [("eight", [0, 1])], _key, "PPO-DR")
    within = _section(md, "Within the wheel limit")
    raw = _section(md, "Raw")
    names = lambda rows: [r.split(" | ")[1] for r in rows]  # noqa: E731
    assert names(within) == [
        "PPO-DR + nominal guard (as shipped) (guarded)",
        "PPO-DR + PlantGuard, margin 0 (guarded)",
        "MPC15",
        "VC + wheel-limit guard (guarded)",
    ]  # the oracle and VC commanded a wheel over q_max: only behind a guard
    assert names(raw) == ["MPC15-oracle", "VC", "PPO-DR, raw (no guard)", "MPC15"]
    assert any("(a wheel over q_max, no guarded run): MPC15-oracle." in line for line in md)
    cell = summary["eight"]["cells"]["PPO-DR + nominal guard (as shipped)"]
    per_seed_cost = [0.90 * 10.5, 0.94 * 10.5]
    assert cell["over_runs"]["cost"]["mean"] == pytest.approx(np.mean(per_seed_cost))
    assert cell["over_runs"]["cost"]["std"] == pytest.approx(np.std(per_seed_cost, ddof=1))
    assert cell["runs"]["seed 1"]["vs_mpc15"]["relative_percent"] == pytest.approx(-6.0)
    assert cell["runs"]["seed 0"]["ratio_oracle"] == pytest.approx(0.90 * 10.5 / 8.5)
    assert (
        "| PPO-DR + nominal guard (as shipped) (guarded) | 2 | 9.6600 ± 0.2970 | -8.0 ± 2.8 (-10.0 to -6.0) |"
        in within[0]
    )
    per_seed_rows = [line for line in md if line.startswith("| PPO-DR") and "| seed " in line]
    assert len(per_seed_rows) == 3 * len(models)
    # the recipe over its seeds: each start's mean over the two runs, paired with the references
    pooled = cell["pooled"]
    mean_run = [0.92 * 10.0, 0.92 * 11.0]  # (0.90 + 0.94) / 2 of MPC15's costs
    assert pooled["cost"] == pytest.approx(np.mean(mean_run))
    assert pooled["vs_mpc15"]["relative_percent"] == pytest.approx(-8.0)
    assert pooled["vs_oracle"]["mean_difference"] == pytest.approx(np.mean(mean_run) - 8.5)
    assert pooled["vs_oracle"]["ci95"][0] < pooled["vs_oracle"]["mean_difference"] < pooled["vs_oracle"]["ci95"][1]
    pooled_rows = [line for line in md if "| 2 seeds pooled |" in line]
    assert len(pooled_rows) == 3 and pooled_rows[1].startswith("| PPO-DR + nominal guard (as shipped) |")
    ratio = np.mean(mean_run) / 8.5
    assert f"| {ratio:.4f} [" in pooled_rows[1]
    # each seed's ratio to the oracle with its paired interval
    one = cell["runs"]["seed 0"]["vs_oracle"]
    assert one["mean_difference"] == pytest.approx(0.90 * 10.5 - 8.5)


def test_the_rliable_section_pools_the_seeds_and_draws_the_profiles(tmp_path):
    script = _script()
    episodes, models, agents = _episodes()
    figure = tmp_path / "profiles.png"
    md, out = script.rliable_section(episodes, models, agents, ["eight"], [0, 1], _key, "PPO-DR", 100, figure)
    assert set(out) == {"MPC15-oracle", "MPC15"}
    row = out["MPC15-oracle"]["PPO-DR + nominal guard (as shipped)"]
    assert (row["runs"], row["episodes"]) == (2, 2)
    ratios = [0.90 * 10 / 8, 0.90 * 11 / 9, 0.94 * 10 / 8, 0.94 * 11 / 9]
    assert row["mean"]["point"] == pytest.approx(np.mean(ratios))
    assert out["MPC15"]["MPC15"]["IQM"]["point"] == pytest.approx(1.0)
    assert figure.stat().st_size > 1000
    assert any("2 training seeds (seed 0, seed 1)" in line for line in md)


def test_the_shipped_guard_keeps_the_nominal_limit_the_raw_network_does_not():
    """On the nominal robot (truth = what the controller knows), seed 0 of the eight: the raw
    network commands a wheel over q_max on some steps, the shipped policy behind its guard on none."""
    script = _script()
    raw = script._episode(("raw", str(SHIPPED), "eight", "nominal", 1.0, 0, False))
    shipped = script._episode(("shipped", str(SHIPPED), "eight", "nominal", 1.0, 0, False))
    assert raw["known_limit_steps"] > 0 and raw["violations"] > 0 and raw["limit_excess"] > 0.0
    assert shipped["known_limit_steps"] == 0 and shipped["violations"] == 0 and shipped["limit_excess"] == 0.0
    assert shipped["steps"] == raw["steps"] == 1200 and shipped["end_reason"] is None


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--seeds", "1"], "--seeds must be at least 2"),
        (["--model", "no/such.zip"], "--model: no file"),
        (["--figure", "x.png"], "--figure needs --rliable"),
        (["--guard", "1.5"], "--guard margins must lie in"),
        (["--no-references", "--no-policy"], "--no-references needs --cache and a policy"),
    ],
)
def test_bad_options_exit_2_before_any_episode(argv, message, tmp_path):
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "robust_policy.py"), *argv, "--cache", str(tmp_path / "c.json")],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "c.json").exists()
