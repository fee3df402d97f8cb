"""The MPC's solver failures reach evaluate.py's outputs: results.json, Table 1 and the robustness table.

``max_iter=0`` makes every solve fail (a test hook), so every step of every MPC episode is a
failure, answered with the safe speed.
"""

from __future__ import annotations

import json
import re

import pytest

from agents.mpc import MPCAgent
from harness.evaluation import main

pytest.importorskip("casadi")

STEPS = 40  # 2 s at the env's 0.05 s step


@pytest.fixture
def failing_mpc(monkeypatch):
    """Every MPCAgent the harness builds has ``max_iter=0``: each solve fails."""
    build = MPCAgent.from_env.__func__  # type: ignore[attr-defined]

    def from_env(cls, env, horizon=15, **settings):
        return build(cls, env, horizon=horizon, **{**settings, "max_iter": 0, "jit": False})

    monkeypatch.setattr(MPCAgent, "from_env", classmethod(from_env))


def _row(table: str, label: str) -> list[str]:
    line = next(line for line in table.splitlines() if line.startswith(f"| {label}"))
    return [cell.strip() for cell in line.strip("|").split("|")[1:]]


def test_table1_and_results_json_report_the_failures(failing_mpc, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["--agents", "VC,MPC3", "--episode-seconds", str(STEPS * 0.05), "--workers", "1", "--no-plots"]
    assert main([*argv, "--out", str(out)]) == 0
    table = capsys.readouterr().out
    assert _row(table, "MPC solver failures") == ["–", f"{STEPS:.1f}"]  # VC has no solver
    doc = json.loads((out / "results.json").read_text())
    mpc = doc["agents"]["MPC3"]
    assert mpc["failures"] == STEPS and mpc["steps"] == STEPS


def test_the_robustness_table_reports_the_failures(failing_mpc, tmp_path, capsys):
    argv = ["--agents", "MPC3,MPC15", "--path", "eight,circle:0.5", "--episode-seconds", str(STEPS * 0.05)]
    assert main([*argv, "--workers", "1", "--no-plots", "--out", str(tmp_path / "out")]) == 0
    tables = capsys.readouterr().out
    header = next(line for line in tables.splitlines() if line.startswith("| Rank | Agent"))
    column = [c.strip() for c in header.strip("|").split("|")].index("Solver failures (steps)")
    rows = [line for line in tables.splitlines() if re.match(r"\| \d+ \| MPC(3|15)( \(guarded\))? \|", line)]
    assert len(rows) == 8  # two agents on two paths, ranked within the wheel limit and raw
    for line in rows:
        cell = [c.strip() for c in line.strip("|").split("|")][column]
        assert float(cell.split()[0]) == STEPS, line
