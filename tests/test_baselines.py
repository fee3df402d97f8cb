"""harness.baselines: which model a run's table row evaluates, and the cost ratios."""

from __future__ import annotations

import pytest

from harness.baselines import ratios, selected_model, train_seed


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
