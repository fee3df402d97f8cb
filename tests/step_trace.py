"""Recorded traces of both envs, to check that a change of the step code changes no result.

``tests/data/step_traces.npz`` holds, for each case of :data:`CASES`, everything the env
returned over a fixed action sequence: observations, rewards, flags and every ``info`` key
(``info["truth"]`` and the batched env's masks, ``final_obs`` and ``final_info`` included),
flattened to one float vector with the key names beside it.  ``tests/test_step_trace.py``
compares the current code with it.

    python tests/step_trace.py --write          # record the fixture from the current code
    python tests/step_trace.py --check --exact  # compare bit for bit (same machine and NumPy)

The recording was made before the envs' step bodies were merged into one; on the machine
that recorded it the merged code reproduces it bit for bit (``--check --exact``).  The test
allows 1e-10 relative, since NumPy's SIMD sin/cos may differ in the last bit between CPUs.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import omr_gym

FIXTURE = Path(__file__).resolve().parent / "data" / "step_traces.npz"
WAYPOINTS = [[0.0, 0.0], [1.0, 0.6], [2.0, 0.0], [3.0, -0.6], [4.0, 0.0], [5.0, 0.5]]

#: name -> (batched, env kwargs). Single cases use gym.make; batched ones the native vector env.
CASES: dict[str, tuple[bool, dict[str, Any]]] = {
    "clip": (False, {}),
    "none": (False, {"saturation": "none"}),
    "scale": (False, {"saturation": "scale"}),
    "priority": (False, {"saturation": "priority", "priority_share": 0.25}),
    "exact-extended-unit": (False, {"integrator": "exact", "observation": "extended", "action_scale": "unit"}),
    "penalty-circle": (False, {"wheel_penalty": 2.0, "path": "circle:0.5"}),
    "line-near": (False, {"path": "line", "max_distance": 0.3}),
    "random-extended": (False, {"path": "random", "observation": "extended"}),
    "waypoints": (False, {"path": WAYPOINTS, "saturation": "scale"}),
    "choice": (False, {"path": ["eight", "circle", "random"], "observation": "extended"}),
    "mild": (False, {"perturbation": "mild"}),
    "realistic-history": (False, {"perturbation": "realistic", "observation": "extended+history"}),
    "harsh-scale": (False, {"perturbation": "harsh", "saturation": "scale"}),
    "realistic-half-none": (False, {"perturbation": "realistic", "perturbation_scale": 0.5, "saturation": "none"}),
    "realistic-priority": (False, {"perturbation": "realistic", "saturation": "priority"}),
    "harsh-unit-extended": (False, {"perturbation": "harsh", "action_scale": "unit", "observation": "extended"}),
    "delay-only": (False, {"perturbation": {"delay_steps": 2}}),
    "vec-next": (True, {"autoreset_mode": "next-step"}),
    "vec-same-paths": (True, {"autoreset_mode": "same-step", "paths": ["eight", "circle", "random"]}),
    "vec-next-extended-scale": (True, {"observation": "extended", "saturation": "scale", "max_distance": 0.6}),
    "vec-realistic-next": (True, {"perturbation": "realistic", "autoreset_mode": "next-step"}),
    "vec-harsh-same-history": (
        True,
        {"perturbation": "harsh", "autoreset_mode": "same-step", "observation": "extended+history"},
    ),
    "vec-realistic-unit-choice": (
        True,
        {"perturbation": "realistic", "action_scale": "unit", "path": ["eight", "random"], "saturation": "none"},
    ),
}
STEPS = 80
EPISODE_STEPS = 30
NUM_ENVS = 3


def _flat(value: Any) -> np.ndarray:
    """A value of an info as float64 (paths by their length, None as NaN)."""
    if isinstance(value, omr_gym.Path):
        return np.array([value.length])
    if value is None:
        return np.array([np.nan])
    if isinstance(value, np.ndarray) and value.dtype == object:
        parts = [_flat(v) for v in value.ravel()]
        size = max((p.size for p in parts), default=0)  # None entries of an array of arrays: NaN rows
        return np.concatenate(
            [np.full(size, np.nan) if v is None else p for v, p in zip(value.ravel(), parts, strict=True)]
        )
    if isinstance(value, np.ndarray) and value.dtype.names:
        return np.concatenate([np.asarray(value[name], float).ravel() for name in value.dtype.names])
    return np.asarray(value, dtype=float).ravel()


def _items(prefix: str, info: dict[str, Any]) -> Iterator[tuple[str, np.ndarray]]:
    for key in sorted(info):
        value = info[key]
        if isinstance(value, dict):
            yield from _items(f"{prefix}{key}.", value)
        elif isinstance(value, np.ndarray) and value.dtype.names:
            for name in value.dtype.names:
                yield f"{prefix}{key}.{name}", np.asarray(value[name], float).ravel()
        else:
            yield f"{prefix}{key}", _flat(value)


class _Trace:
    def __init__(self) -> None:
        self.names: list[str] = []
        self.values: list[np.ndarray] = []

    def add(self, event: str, **parts: Any) -> None:
        for key, value in parts.items():
            if isinstance(value, dict):
                for name, v in _items(f"{key}.", value):
                    self.names.append(f"{event}:{name}:{v.size}")
                    self.values.append(v)
            else:
                v = _flat(value)
                self.names.append(f"{event}:{key}:{v.size}")
                self.values.append(v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array("\n".join(self.names)), np.concatenate(self.values)


def _actions(rng: np.random.Generator, unit: bool, shape: tuple[int, ...]) -> np.ndarray:
    low, high = (-1.2, 1.2) if unit else (-0.05, 0.45)
    a = rng.uniform(low, high, size=shape)
    if rng.random() < 0.1:  # now and then a stop
        a[...] = -1.0 if unit else 0.0
    return a.astype(np.float32)


def run_case(name: str) -> tuple[np.ndarray, np.ndarray]:
    """The trace of case ``name``: (key names with sizes, joined by newlines; the values)."""
    batched, kwargs = CASES[name]
    kwargs = dict(kwargs)
    unit = kwargs.get("action_scale") == "unit"
    rng = np.random.default_rng(sum(map(ord, name)))
    trace = _Trace()
    if batched:
        env: Any = gym.make_vec(
            omr_gym.ENV_ID,
            num_envs=NUM_ENVS,
            vectorization_mode="vector_entry_point",
            max_episode_steps=EPISODE_STEPS,
            **kwargs,
        )
        obs, info = env.reset(seed=11)
        trace.add("reset", obs=obs, info=info)
        for t in range(STEPS):
            obs, reward, terminated, truncated, info = env.step(_actions(rng, unit, (NUM_ENVS, 1)))
            trace.add(f"{t}", obs=obs, reward=reward, terminated=terminated, truncated=truncated, info=info)
            if t == STEPS // 2:  # a partial reset
                obs, info = env.reset(options={"reset_mask": [True, False, True]})
                trace.add(f"{t}r", obs=obs, info=info)
    else:
        env = gym.make(omr_gym.ENV_ID, max_episode_steps=EPISODE_STEPS, **kwargs)
        obs, info = env.reset(seed=11)
        trace.add("reset", obs=obs, info=info)
        for t in range(STEPS):
            obs, reward, terminated, truncated, info = env.step(_actions(rng, unit, (1,)))
            trace.add(f"{t}", obs=obs, reward=reward, terminated=terminated, truncated=truncated, info=info)
            if terminated or truncated:
                obs, info = env.reset()
                trace.add(f"{t}r", obs=obs, info=info)
        paper_obs, paper_info = env.reset(options={"scenario": "paper"})
        trace.add("paper", obs=paper_obs, info=paper_info)
    env.close()
    return trace.arrays()


def record() -> dict[str, np.ndarray]:
    """Every case's trace, as the fixture's arrays (``<case>.names``, ``<case>.values``)."""
    out = {}
    for name in CASES:
        out[f"{name}.names"], out[f"{name}.values"] = run_case(name)
    return out


def _entries(names: str, values: np.ndarray) -> dict[str, np.ndarray]:
    """``{"event:key": values}`` of a trace, in order."""
    out, at = {}, 0
    for entry in names.split("\n"):
        name, size = entry.rsplit(":", 1)
        out[name] = values[at : at + int(size)]
        at += int(size)
    return out


def _mask(name: str, entries: dict[str, np.ndarray]) -> np.ndarray | None:
    """The innermost Gymnasium mask of entry ``name`` among ``entries`` (``_key`` beside ``key``), or None."""
    event, key = name.split(":", 1)
    parts = key.split(".")
    for depth in range(len(parts) - 1, 0, -1):
        candidate = f"{event}:{'.'.join(parts[:depth])}._{parts[depth]}"
        if candidate in entries:
            return entries[candidate].astype(bool)
    return None


def _added(key: str) -> bool:
    """Keys the current code gives that the recording did not have (see :func:`compare`)."""
    path = key.split(":", 1)[1]
    return "truth._" in path or path.endswith("TimeLimit.truncated") or path.rsplit(".", 1)[-1] in ("cost", "_cost")


def compare(name: str, fixture: Any, exact: bool) -> str | None:
    """None if case ``name`` matches the fixture, else a one-line description of the first mismatch.

    Where the batched env masks a key out (Gymnasium's ``"_" + key``), only the sub-envs
    it is given for are compared.  The current code may give more keys than the fixture only
    where the recording's batched env gave none: the masks inside ``info["truth"]`` (a dict of
    arrays with masks, where the recording had a NumPy record array); ``info["cost"]``, the
    constraint cost added since; and ``info["TimeLimit.truncated"]``, which importing rl-zoo3
    adds to every Gymnasium time limit (it replaces Gymnasium's ``TimeLimit`` wrapper).
    """
    got = _entries(*(str(a) if i == 0 else a for i, a in enumerate(run_case(name))))
    want = _entries(str(fixture[f"{name}.names"]), fixture[f"{name}.values"])
    missing = [k for k in want if k not in got]
    if missing:
        return f"{name}: {len(missing)} keys missing, first {missing[0]!r}"
    extra = [k for k in got if k not in want and not _added(k)]
    if extra:
        return f"{name}: {len(extra)} keys added, first {extra[0]!r}"
    for key, old in want.items():
        new = got[key]
        mask = _mask(key, want)
        if mask is not None and mask.size and old.size % mask.size == 0 and new.size == old.size:
            old, new = old.reshape(mask.size, -1)[mask].ravel(), new.reshape(mask.size, -1)[mask].ravel()
        if new.shape != old.shape:
            return f"{name}: {key} has {new.size} values, the recording {old.size}"
        if exact:
            same = (new == old) | (np.isnan(new) & np.isnan(old))
        else:
            same = np.isclose(new, old, rtol=1e-10, atol=1e-12, equal_nan=True)
        if not same.all():
            i = int(np.flatnonzero(~same)[0])
            return f"{name}: {key} differs: {new[i]!r} != {old[i]!r} ({int((~same).sum())} of {same.size} values)"
    return None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="record the fixture from the current code")
    parser.add_argument("--check", action="store_true", help="compare the current code with the fixture")
    parser.add_argument("--exact", action="store_true", help="with --check: bit for bit")
    args = parser.parse_args(argv)
    if args.write:
        FIXTURE.parent.mkdir(exist_ok=True)
        np.savez_compressed(FIXTURE, **record())
        print(f"wrote {FIXTURE} ({FIXTURE.stat().st_size / 1e3:.0f} kB)")
    if args.check:
        fixture = np.load(FIXTURE)
        failures = [msg for name in CASES if (msg := compare(name, fixture, args.exact))]
        for msg in failures:
            print(msg)
        print(f"{len(CASES) - len(failures)} of {len(CASES)} cases match ({'exact' if args.exact else '1e-10'})")
        return 1 if failures else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
