"""The layers point one way, and the env library needs neither torch nor the agents.

omr_gym (maths, envs, wrappers, metrics, rollout) <- agents <- harness <- evaluate.py / train.py.
The imports are read from the source with ``ast`` (function-local imports included), not by
a text search.
"""

from __future__ import annotations

import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = {"omr_gym": 0, "agents": 1, "harness": 2}


def imported_top_levels(path: pathlib.Path) -> set[str]:
    """Top-level package names imported anywhere in a module (function-local imports too)."""
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def modules(package: str) -> list[pathlib.Path]:
    return sorted((ROOT / package).rglob("*.py"))


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_no_package_imports_a_layer_above_it(package):
    above = {name for name, level in LAYERS.items() if level > LAYERS[package]}
    offenders = {
        str(path.relative_to(ROOT)): sorted(imported_top_levels(path) & above)
        for path in modules(package)
        if imported_top_levels(path) & above
    }
    assert not offenders, f"{package} imports layers above it: {offenders}"


def test_the_import_parser_sees_function_local_imports(tmp_path):
    module = tmp_path / "m.py"
    module.write_text("import os\n\ndef f():\n    from agents.mpc import MPCAgent\n    import harness.grid\n")
    assert imported_top_levels(module) == {"os", "agents", "harness"}


def test_env_library_and_batched_env_import_neither_torch_nor_agents():
    code = (
        "import sys, gymnasium as gym, omr_gym\n"
        "envs = gym.make_vec('OMRPathFollow-v0', num_envs=4, vectorization_mode='vector_entry_point')\n"
        "envs.reset(seed=0); envs.step([0.2] * 4)\n"
        "env = gym.make('OMRPathFollow-v0'); env.reset(seed=0); env.step([0.2])\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'agents', 'harness', 'casadi', 'matplotlib')"
        " if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_the_sb3_adapter_and_the_recipes_are_where_sb3_is_imported():
    importers = [
        p.relative_to(ROOT / "omr_gym").as_posix()
        for p in modules("omr_gym")
        if "stable_baselines3" in imported_top_levels(p)
    ]
    assert sorted(importers) == ["hyperparams/recipes.py", "sb3.py"]
