"""harness.statistics and benchmarks/rliable_report.py on small synthetic results (no training, no rollout)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rliable", reason="the stats extra is not installed (pip install -e .[stats])")

from harness.baselines import HELD_OUT_PATHS
from harness.statistics import (
    AGGREGATES,
    interval_estimates,
    normalised_scores,
    plot_profiles,
    profile,
    profiles,
    score_matrix,
)

ROOT = Path(__file__).resolve().parents[1]
STARTS = 4  # starts per path: 12 episodes per run, a multiple of 4 so that the IQM keeps whole scores


def _result(costs: dict[str, list[float]]) -> dict:
    return {"held_out": {p: {"cost": c, "saturated": [0] * len(c), "end": [None] * len(c)} for p, c in costs.items()}}


def _synthetic(seed: int = 0, runs: int = 3) -> tuple[dict, list[dict], np.ndarray]:
    """MPC15's costs, ``runs`` results with known ratios to them, and those ratios (runs x episodes)."""
    rng = np.random.default_rng(seed)
    mpc = {p: list(rng.uniform(5.0, 20.0, STARTS)) for p in HELD_OUT_PATHS}
    ratios = rng.uniform(0.9, 1.6, size=(runs, STARTS * len(HELD_OUT_PATHS)))
    results = []
    for row in ratios:
        per_path = np.split(row, len(HELD_OUT_PATHS))
        results.append(
            _result({p: list(np.asarray(mpc[p]) * r) for p, r in zip(HELD_OUT_PATHS, per_path, strict=True)})
        )
    return _result(mpc), results, ratios


def _direct_iqm(scores: np.ndarray) -> float:
    """The interquartile mean computed by hand: drop the lowest and highest quarter, average the rest."""
    flat = np.sort(scores.ravel())
    quarter = len(flat) // 4
    return float(flat[quarter : len(flat) - quarter].mean())


def test_normalised_scores_divide_each_episode_by_mpc15s_cost_on_the_same_start():
    reference, results, ratios = _synthetic()
    np.testing.assert_allclose(normalised_scores(results[0], reference), ratios[0], rtol=1e-12)
    np.testing.assert_allclose(score_matrix(results, reference), ratios, rtol=1e-12)
    # Fewer starts than MPC15 ran: the first ones of MPC15's.
    short = _result({p: results[0]["held_out"][p]["cost"][:2] for p in HELD_OUT_PATHS})
    assert normalised_scores(short, reference).shape == (2 * len(HELD_OUT_PATHS),)


def test_the_iqm_is_the_interquartile_mean_of_all_runs_and_episodes():
    reference, results, _ = _synthetic()
    scores = score_matrix(results, reference)
    points, intervals = interval_estimates({"algo": scores}, reps=300)
    iqm = list(AGGREGATES).index("IQM")
    assert points["algo"][iqm] == pytest.approx(_direct_iqm(scores), rel=1e-12)
    # rliable's median: of each start's mean over the seeds.
    assert points["algo"][list(AGGREGATES).index("median")] == pytest.approx(float(np.median(scores.mean(axis=0))))
    assert points["algo"][list(AGGREGATES).index("mean")] == pytest.approx(float(scores.mean()))
    low, high = intervals["algo"][:, iqm]
    assert low < points["algo"][iqm] < high  # three seeds that differ: an interval of positive width
    # The IQM ignores the extreme quarters: a wild outlier in one episode does not move it much.
    wild = scores.copy()
    wild[0, 0] = 1e6
    assert interval_estimates({"a": wild}, reps=10)[0]["a"][iqm] == pytest.approx(_direct_iqm(wild))
    assert _direct_iqm(wild) < 2.0


def test_the_intervals_are_reproducible_and_collapse_with_one_seed():
    reference, results, _ = _synthetic(runs=3)
    scores = score_matrix(results, reference)
    first = interval_estimates({"a": scores}, reps=200, seed=5)[1]["a"]
    again = interval_estimates({"a": scores}, reps=200, seed=5)[1]["a"]
    np.testing.assert_array_equal(first, again)
    state = np.random.get_state()[1].copy()  # noqa: NPY002 (what rliable draws from)
    other = interval_estimates({"a": scores}, reps=200, seed=6)[1]["a"]
    assert not np.array_equal(first, other)
    assert np.array_equal(np.random.get_state()[1], state)  # noqa: NPY002 (the caller's, left as it was)
    one = score_matrix(results[:1], reference)
    points, intervals = interval_estimates({"a": one}, reps=50)
    np.testing.assert_allclose(intervals["a"][0], points["a"])
    np.testing.assert_allclose(intervals["a"][1], points["a"])


def test_the_profile_counts_the_episodes_at_most_tau_and_the_figure_is_written(tmp_path):
    reference, results, _ = _synthetic()
    scores = score_matrix(results, reference)
    taus = [0.8, 1.0, 1.2, 1.7]
    direct = [float(np.mean(scores <= t)) for t in taus]
    assert list(profile(scores, taus)) == direct
    assert direct[0] == 0.0 and direct[-1] == 1.0
    curves, bands = profiles({"a": scores}, taus, reps=100)
    np.testing.assert_allclose(curves["a"], direct)
    assert bands["a"].shape == (2, len(taus)) and np.all(bands["a"][0] <= bands["a"][1] + 1e-12)
    png = plot_profiles(curves, bands, taus, tmp_path / "fig" / "profiles.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_on_other_starts_than_mpc15s_are_refused():
    reference, results, _ = _synthetic()
    with pytest.raises(ValueError, match="MPC15 ran only"):
        normalised_scores(_result({p: [1.0] * (STARTS + 1) for p in HELD_OUT_PATHS}), reference)
    with pytest.raises(ValueError, match="held-out path 'eight' missing"):
        normalised_scores({"held_out": {}}, reference)
    with pytest.raises(ValueError, match="different numbers of starts"):
        score_matrix([results[0], _result({p: [1.0] * 2 for p in HELD_OUT_PATHS})], reference)


def _report_module():
    spec = importlib.util.spec_from_file_location("rliable_report", ROOT / "benchmarks" / "rliable_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _results_file(tmp_path: Path) -> tuple[Path, np.ndarray]:
    reference, results, ratios = _synthetic(runs=3)
    reference["constant"] = results[0]
    reference["constant_guarded"] = results[1]
    rows = [
        {"algo": "ppo", "seed": 1000 * (i + 1), "steps": 100, "recipe": "abc", "final": r, "guarded": r}
        for i, r in enumerate(results)
    ]
    rows.append({"algo": "ppo_guarded", "seed": 1000, "steps": 100, "recipe": "def", "final": results[1],
                 "raw": results[2], "guarded": results[1]})  # fmt: skip
    folder = tmp_path / "baselines"
    folder.mkdir()
    (folder / "results.json").write_text(json.dumps(rows))
    (folder / "mpc15.json").write_text(json.dumps(reference))
    return folder / "results.json", ratios


def test_the_report_groups_seeds_prints_the_iqm_and_counts_and_writes_the_figure(tmp_path):
    results, ratios = _results_file(tmp_path)
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "rliable_report.py"), "--results", str(results), "--reps", "100"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = {line.split(" | ")[0].lstrip("| "): line for line in out.stdout.splitlines() if line.startswith("| ")}
    ppo = lines["ppo, raw"].split(" | ")
    assert ppo[1].startswith(f"{_direct_iqm(ratios):.3f} [")
    assert ppo[-3:] == ["3", str(ratios.size), "0 |"]
    # A run rated behind its guard: "raw" is its raw network's evaluation, not "final".
    assert lines["ppo_guarded, raw"].split(" | ")[1].startswith(f"{_direct_iqm(ratios[2:3]):.3f} [")
    assert lines["ppo_guarded, guarded"].split(" | ")[1].startswith(f"{_direct_iqm(ratios[1:2]):.3f} [")
    assert "Seeds: ppo 3, ppo_guarded 1, constant u_ref 1. Episodes per seed: 12" in out.stdout
    assert (results.parent / "rliable_profiles.png").is_file()
    only = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "rliable_report.py"), "--results", str(results), "--reps", "10",
         "--algos", "ppo_guarded", "--records", "guarded"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert only.returncode == 0, only.stderr
    names = [line.split(" | ")[0].lstrip("| ") for line in only.stdout.splitlines() if line.startswith("| ")]
    # Constant u_ref behind the guard beside the guarded evaluations (the within-the-limit rows).
    assert names == ["algorithm, evaluation", "ppo_guarded, guarded", "constant u_ref, guarded"]
    constant = next(line for line in only.stdout.splitlines() if line.startswith("| constant u_ref, guarded"))
    assert constant.split(" | ")[1].startswith(f"{_direct_iqm(ratios[1:2]):.3f} [")


def test_the_report_merges_several_results_files(tmp_path):
    results, ratios = _results_file(tmp_path)
    rows = json.loads(results.read_text())
    first, second = results.with_name("ppo.json"), tmp_path / "sac.json"  # MPC15's file beside the first
    first.write_text(json.dumps(rows[:2]))
    second.write_text(json.dumps([rows[2], {**rows[3], "algo": "sac"}]))
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "rliable_report.py"), "--results", str(first), str(second),
         "--reps", "10", "--records", "raw", "--figure", str(tmp_path / "p.png")],
        capture_output=True, text=True, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    lines = {line.split(" | ")[0].lstrip("| "): line.split(" | ") for line in out.stdout.splitlines()}
    assert lines["ppo, raw"][1].startswith(f"{_direct_iqm(ratios):.3f} [") and lines["ppo, raw"][-3] == "3"
    assert lines["sac, raw"][1].startswith(f"{_direct_iqm(ratios[2:3]):.3f} [")  # its raw network
    assert "Seeds: ppo 3, sac 1, constant u_ref 1." in out.stdout


def test_the_report_refuses_bad_input_with_exit_2(tmp_path):
    results, _ = _results_file(tmp_path)
    script = str(ROOT / "benchmarks" / "rliable_report.py")
    for args, message in (
        (["--results", str(tmp_path / "none.json")], "--results"),
        (["--results", str(results), "--records", "best"], "--records 'best'; valid choices: raw, guarded"),
        (["--results", str(results), "--reps", "0"], "argument --reps: must be a positive integer"),
        (["--results", str(results), "--algos", "a2c"], "--algos a2c: not in"),
        (["--results", str(results), str(tmp_path / "none.json")], "--results: results file"),
    ):
        out = subprocess.run([sys.executable, script, *args], capture_output=True, text=True, timeout=120)
        assert out.returncode == 2 and message in out.stderr, (args, out.stderr)
    rows = json.loads(results.read_text())
    del rows[0]["guarded"]
    results.write_text(json.dumps(rows))
    with pytest.raises(ValueError, match=r"ppo: seeds \[1000\] have no 'guarded' evaluation"):
        _report_module().groups(rows, ["guarded"])
