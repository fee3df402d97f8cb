"""The info schema is declared once and both envs return exactly its keys."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from omr_gym import ENV_ID
from omr_gym.info import INFO_KEYS, RESET_KEYS, STATE_KEYS, STEP_KEYS, TRUTH_FIELDS, TRUTH_KEY
from omr_gym.paths import Path
from omr_gym.sb3 import SB3VecEnv
from omr_gym.vector_env import OMRPathFollowVectorEnv

SHAPES = {k.name: k.shape for k in INFO_KEYS}


def test_single_env_returns_the_schemas_keys_and_shapes():
    env = gym.make(ENV_ID)
    _, info = env.reset(seed=0)
    assert set(info) == set(STATE_KEYS) | set(RESET_KEYS)
    _, _, _, _, info = env.step(np.array([0.2], np.float32))
    assert set(info) == set(STATE_KEYS) | set(STEP_KEYS)
    for key in info:
        assert np.shape(info[key]) == SHAPES[key], key


def test_batched_env_returns_the_same_keys_stacked():
    n = 3
    venv = OMRPathFollowVectorEnv(num_envs=n, max_episode_steps=2, autoreset_mode="same-step")
    _, infos = venv.reset(seed=0)
    assert {k for k in infos if not k.startswith("_")} == set(STATE_KEYS) | set(RESET_KEYS)
    _, _, _, _, infos = venv.step(np.full(n, 0.2))
    assert {k for k in infos if not k.startswith("_")} == set(STATE_KEYS) | set(STEP_KEYS)
    for key in STATE_KEYS + STEP_KEYS:
        if key == TRUTH_KEY:  # a dict of stacked fields with their masks, as SyncVectorEnv stacks a dict
            for field, shape, _, _ in TRUTH_FIELDS:
                assert np.shape(infos[key][field]) == (n, *shape), field
                assert infos[key]["_" + field].shape == (n,) and infos[key]["_" + field].all(), field
        else:
            assert np.shape(infos[key]) == (n, *SHAPES[key]), key
    _, _, _, truncated, infos = venv.step(np.full(n, 0.2))  # the time limit: every sub-env resets
    assert truncated.all()
    assert {k for k in infos["final_info"] if not k.startswith("_")} == set(STATE_KEYS) | set(STEP_KEYS)


#: The SI units an info value may be given in.
UNITS = {"m", "rad", "m/s", "rad/s"}


def test_every_key_has_a_unit_or_says_it_has_none_and_a_meaning():
    assert len({k.name for k in INFO_KEYS}) == len(INFO_KEYS)
    assert all(k.when in ("state", "reset", "step") and k.meaning for k in INFO_KEYS)
    for name, unit, shape in [(k.name, k.unit, k.shape) for k in INFO_KEYS] + [
        (f"truth.{f}", u, s) for f, s, u, _ in TRUTH_FIELDS
    ]:
        if not unit:  # "" says the value has no unit: a flag, a cost, a factor or an object
            continue
        parts = [part.strip() for part in unit.split(",")]
        assert set(parts) <= UNITS, (name, unit)
        # one unit for the value, or one per component of a vector
        assert len(parts) == 1 or (len(shape) == 1 and len(parts) == shape[0]), (name, unit, shape)


def test_keys_with_a_unit_hold_numbers_and_the_others_flags_costs_or_objects():
    env = gym.make(ENV_ID, perturbation="mild")
    _, reset_info = env.reset(seed=0)
    _, _, _, _, step_info = env.step(np.array([0.2], np.float32))
    info = {**reset_info, **step_info}
    for key in INFO_KEYS:
        value = info[key.name]
        if key.unit:
            assert np.asarray(value).dtype.kind == "f", (key.name, value)
        else:
            assert isinstance(value, (bool, dict, Path)) or key.name.startswith("cost_"), (key.name, value)


def test_sb3_adapter_refuses_keys_it_cannot_give_at_every_step():
    with pytest.raises(ValueError, match=r"info_keys \['path'\] are not given at every step"):
        SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2), info_keys=("path",))
    with pytest.raises(ValueError, match="not given at every step"):
        SB3VecEnv(OMRPathFollowVectorEnv(num_envs=2), info_keys=("speeed",))


def test_the_docs_table_is_the_schema():
    import pathlib

    doc = (pathlib.Path(__file__).resolve().parents[1] / "docs" / "environment.md").read_text()
    table = doc.split("<!-- info-keys")[1].split("<!-- /info-keys -->")[0]
    rows = [line for line in table.splitlines() if line.startswith("| `")]
    expected = [
        f"| `{k.name}` | {k.unit or '–'} | {k.shape if k.shape else '()'} | {k.when} | {k.meaning} |" for k in INFO_KEYS
    ]
    assert rows == expected
