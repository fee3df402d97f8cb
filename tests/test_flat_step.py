"""``benchmarks/flat_step.py`` times the env's own step: its flat copy returns what the env returns, bit for bit.

docs/benchmarks.md quotes its timing as the cost of the formulas' function structure; that
holds only while the flat copy is the same step, which the script checks before it times
and these tests check in the suite.
"""

from __future__ import annotations

import runpy
from pathlib import Path

import pytest
from conftest import perturb_stage_cost

FLAT = Path(__file__).resolve().parents[1] / "benchmarks" / "flat_step.py"


@pytest.fixture(scope="module")
def flat():
    return runpy.run_path(str(FLAT))


def test_the_flat_step_returns_what_the_env_returns(flat):
    flat["check"](1500)  # SystemExit at the first difference


def test_a_step_that_differs_is_not_timed(flat, monkeypatch):
    perturb_stage_cost(monkeypatch, "tracking", (1 + 1e-12))
    with pytest.raises(SystemExit, match=r"differs from the env.s step at step 0"):
        flat["check"](50)
