"""``python -m harness.zoo enjoy`` runs headless where there is no display (rl-zoo3 is not run)."""

from __future__ import annotations

import runpy
import sys

import pytest

from harness import zoo


@pytest.fixture
def ran(monkeypatch):
    """The command line each harness.zoo call hands to rl-zoo3 (runpy is replaced by a recorder)."""
    calls: list[list[str]] = []
    monkeypatch.setattr(runpy, "run_module", lambda module, **_: calls.append(list(sys.argv)))
    monkeypatch.setattr(sys, "argv", ["harness.zoo"])
    monkeypatch.setattr(sys, "platform", "linux")
    return calls


ARGS = ["--algo", "ppo", "--env", "OMRPathFollow-v0", "-f", "logs", "-n", "1200"]


def test_enjoy_adds_no_render_without_a_display(ran, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert zoo.main(["enjoy", *ARGS]) == 0
    assert ran == [["rl_zoo3.enjoy", *ARGS, "--no-render"]]
    assert "no display, adding --no-render" in capsys.readouterr().err
    zoo.main(["enjoy", *ARGS, "--no-render"])  # given already: not twice
    assert ran[-1] == ["rl_zoo3.enjoy", *ARGS, "--no-render"]


@pytest.mark.parametrize("variable", ["DISPLAY", "WAYLAND_DISPLAY"])
def test_enjoy_renders_where_there_is_a_display(ran, monkeypatch, variable):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv(variable, ":0")
    zoo.main(["enjoy", *ARGS])
    assert ran == [["rl_zoo3.enjoy", *ARGS]]
