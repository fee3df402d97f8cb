"""Shared helpers: the drive helper and the lockstep of a batched env with single envs.

The fast loop is ``python -m pytest -m "not slow"``; the README's test command runs
everything.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from hypothesis import settings

from omr_gym.info import TRUTH_FIELDS, TRUTH_KEY

# CI runs the property tests on a fixed sequence of examples (Hypothesis's derandomize), so
# that a submission's CI result is the one its author saw with CI=true; a developer's runs
# keep exploring new examples.
settings.register_profile("ci", derandomize=True, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


#: Configurations of the paper's robot on one path whose every stage the kernels compile (strategies,
#: integrators, observations, action scales, paths, orientations, the wheel penalty): the
#: configurations test_kernel.py and test_batched_kernel.py both check, each adding its own.
STAGE_CONFIGS = [
    {},
    {"saturation": "scale"},
    {"saturation": "priority", "priority_share": 0.25},
    {"saturation": "none"},
    {"integrator": "exact", "observation": "extended", "action_scale": "unit"},
    {"path": "circle:0.5", "wheel_penalty": 2.0},
    {"path": "line", "theta_d": "tangent"},
]


@pytest.fixture(autouse=True)
def _environment_restored() -> Iterator[None]:
    """Each test leaves os.environ as it found it: a variable set by code under test (e.g. a
    thread count) would otherwise reach the worker processes of later tests, whose floats it
    can change."""
    saved = dict(os.environ)
    yield
    if os.environ != saved:
        os.environ.clear()
        os.environ.update(saved)


#: A small open waypoint path (m), for tests that need a WaypointPath.
WAYPOINTS = np.array([[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6], [4.0, 0.0], [5.0, 0.5]])


def drive(env: gym.Env, agent: Any, steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """``steps`` steps of ``agent`` from ``reset(seed)``; returns the actions, the last observation and info."""
    obs, info = env.reset(seed=seed)
    agent.reset()
    actions = []
    for _ in range(steps):
        u = agent.act(obs, info)
        actions.append(u)
        obs, _, terminated, truncated, info = env.step(np.array([u]))
        if terminated or truncated:
            break
    return np.array(actions), obs, info


# ---------------------------------------------------------------- the batched env in lockstep
def uniform_actions(n: int, steps: int, seed: int) -> list[np.ndarray]:
    """``steps`` float32 actions (n, 1) uniform in [-0.05, 0.45] m/s: some outside the box, clipped."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(-0.05, 0.45, size=(n, 1)).astype(np.float32) for _ in range(steps)]


#: What :func:`lockstep` counts (every key present, zero when it never happened).
LOCKSTEP_COUNTS = ("ends", "terminated", "truncated", "saturated", "off_path", "path_end")


class _Recorded(gym.Wrapper):
    """A single env that keeps what its calls returned, for the lockstep's per-env checks."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.calls: list[tuple[Any, ...]] = []

    def reset(self, **kwargs: Any) -> Any:
        out = self.env.reset(**kwargs)
        self.calls.append(("reset", out))
        return out

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self.calls.append(("step", action, out, self.env.unwrapped.path))  # the path it stepped on
        return out


def lockstep(
    batched: Any,
    make_single: Callable[[int], gym.Env],
    actions: Iterable[np.ndarray],
    *,
    seed: int,
    options: dict[str, Any] | None = None,
    mode: AutoresetMode = AutoresetMode.SAME_STEP,
    keys: Sequence[str] = (),
    truth: bool = False,
    atol: float = 1e-12,
    rtol: float = 0.0,
    truncation_when_terminated: bool = True,
    on_reset: Callable[[int, Any, dict[str, Any]], None] | None = None,
    on_step: Callable[[int, Any, Any, tuple[Any, ...]], None] | None = None,
) -> Counter[str]:
    """Step ``batched`` and Gymnasium's SyncVectorEnv of single envs with the same actions, comparing each step.

    Sub-env i of the reference is ``make_single(i)``; both are reset with ``seed`` (sub-env i
    gets seed + i) and ``options`` and autoreset in ``mode``.  Compared at every reset and
    step, to ``atol`` / ``rtol``: the observations (the batched ones also lie in its space),
    the rewards, the terminations and truncations (exactly; with
    ``truncation_when_terminated=False`` a truncation only where the episode did not
    terminate), each of ``keys`` in the info (presence, its ``_key`` mask, the values where
    set; ``"path"`` by length), every field of ``info["truth"]`` if ``truth``, and in
    same-step mode the final observations and the final infos' ``keys`` and truth.

    Args:
        batched: The batched env, made with ``mode``.
        make_single: Sub-env index -> the single env the batched sub-env must equal.
        actions: One (N, ...) array of actions per step.
        seed: The reset seed.
        options: The reset options.
        mode: The autoreset mode of both.
        keys: The info keys to compare.
        truth: Whether to compare ``info["truth"]`` field by field.
        atol: Absolute tolerance of every comparison of numbers.
        rtol: Relative tolerance of every comparison of numbers.
        truncation_when_terminated: Compare the truncation flag also where the step terminated.
        on_reset: Called as ``on_reset(i, obs, info)`` with each single env's own reset results.
        on_step: Called as ``on_step(i, path, action, (obs, reward, terminated, truncated, info))``
            with each single env's own step results and the path it stepped on.

    Returns:
        Counts over the reference's steps: ``ends``, ``terminated``, ``truncated`` (without a
        termination) and, for steps whose info has them, ``saturated``, ``off_path``, ``path_end``.
    """
    n = batched.num_envs
    reference = SyncVectorEnv([lambda i=i: _Recorded(make_single(i)) for i in range(n)], autoreset_mode=mode)
    envs: list[_Recorded] = reference.envs  # type: ignore[assignment]

    def close(a: Any, b: Any, what: str) -> None:
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=atol, err_msg=what)

    def same_info(a: dict[str, Any], b: dict[str, Any], where: str) -> None:
        for key in keys:
            assert (key in a) == (key in b), f"{where}{key}"
            if key not in a:
                continue
            mask = a["_" + key]
            np.testing.assert_array_equal(mask, b["_" + key], err_msg=f"{where}_{key}")
            if key == "path":  # built alike from the same spec and seed: their lengths agree to 1e-12 m
                np.testing.assert_allclose(
                    [p.length for p in a[key][mask]], [p.length for p in b[key][mask]], rtol=0, atol=1e-12
                )
            else:
                close(a[key][mask], b[key][mask], f"{where}{key}")
        if truth:
            np.testing.assert_array_equal(a["_" + TRUTH_KEY], b["_" + TRUTH_KEY], err_msg=f"{where}_truth")
            mask = a["_" + TRUTH_KEY]
            for field, *_ in TRUTH_FIELDS:
                close(a[TRUTH_KEY][field][mask], b[TRUTH_KEY][field][mask], f"{where}truth.{field}")

    def report_calls() -> None:
        for i, env in enumerate(envs):
            for call in env.calls:
                if call[0] == "reset" and on_reset is not None:
                    on_reset(i, *call[1])
                elif call[0] == "step" and on_step is not None:
                    on_step(i, call[3], call[1], call[2])
            env.calls.clear()

    ob, ib = batched.reset(seed=seed, options=options)
    os_, is_ = reference.reset(seed=seed, options=options)
    report_calls()
    assert batched.observation_space.contains(ob)
    close(ob, os_, "obs")
    same_info(ib, is_, "")
    counts: Counter[str] = Counter(dict.fromkeys(LOCKSTEP_COUNTS, 0))
    for action in actions:
        ob, rb, tb, trb, ib = batched.step(action)
        os_, rs, ts, trs, is_ = reference.step(action)
        report_calls()
        assert batched.observation_space.contains(ob)
        close(ob, os_, "obs")
        assert np.shape(rb) == np.shape(rs), (np.shape(rb), np.shape(rs))
        close(rb, rs, "reward")
        np.testing.assert_array_equal(tb, ts, err_msg="terminated")
        if truncation_when_terminated:
            np.testing.assert_array_equal(trb, trs, err_msg="truncated")
        else:
            np.testing.assert_array_equal(trb & ~tb, trs & ~ts, err_msg="truncated")
        same_info(ib, is_, "")
        done = ts | trs
        if mode is AutoresetMode.SAME_STEP and done.any():
            for mask in ("_final_obs", "_final_info"):
                np.testing.assert_array_equal(ib[mask], is_[mask], err_msg=mask)
            assert all(batched.single_observation_space.contains(o) for o in ib["final_obs"][done])
            close(np.stack(ib["final_obs"][done]), np.stack(is_["final_obs"][done]), "final_obs")
            same_info(ib["final_info"], is_["final_info"], "final_info.")
        counts["ends"] += int(done.sum())
        counts["terminated"] += int(ts.sum())
        counts["truncated"] += int((trs & ~ts).sum())
        step_info = is_["final_info"] if mode is AutoresetMode.SAME_STEP and done.any() else None
        for key in ("saturated", "off_path", "path_end"):
            for i in range(n):
                source = step_info if step_info is not None and done[i] else is_
                if key in source and source["_" + key][i]:
                    counts[key] += bool(source[key][i])
    return counts


def perturb_stage_cost(monkeypatch: pytest.MonkeyPatch, field: str, factor: float) -> None:
    """Make every stage cost's ``field`` ``factor`` times what it is, in the envs built afterwards.

    The single env compiles its stages from ``omr_gym.kernel.stage_cost``, so the change is
    compiled in; a test that compares results with a recording must then find a difference.
    """
    import omr_gym.kernel

    original = omr_gym.kernel.stage_cost

    def off(*args: Any) -> Any:
        cost = original(*args)
        return cost._replace(**{field: getattr(cost, field) * factor})

    monkeypatch.setattr(omr_gym.kernel, "stage_cost", off)
