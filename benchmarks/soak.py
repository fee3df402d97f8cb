"""Soak test: millions of env-steps under random configurations and random actions.

    python benchmarks/soak.py [--steps 1000000] [--seed 0] [--batch 256] [--single-share 0.02]

Each segment draws a random valid configuration (every saturation strategy and priority
share, both integrators and observations, dt, u_ref <= u_max, q_max, gains, robot
geometry, cost weights, theta_d) and a path per sub-env (the figure eight, circles of any
radius, lines that end, waypoint splines, now and then a random curve), then steps the
batched env (``--batch`` sub-envs, short time limits so that autoresets happen) or, for
``--single-share`` of the steps, single envs, with random actions: the bounds 0 and u_max,
values inside the box and values outside it, float32 or float64.

Counted per step: crashes (an exception from the env), and violations: a non-finite
observation, reward or numeric info value; an observation outside the observation space;
an applied wheel speed above q_max (1 + SATURATION_TOLERANCE) under clip, scale or priority;
``saturated`` disagreeing with the commanded wheel speeds.  NumPy warnings are counted
apart (they are not violations).  Prints a summary table; exits 1 on any crash or
violation, with the first few reproducers (configuration, seed, step).  Results:
docs/soak.md.
"""

from __future__ import annotations

import argparse
import inspect
import math
import platform
import sys
import time
import traceback
import warnings
from collections import Counter
from typing import Any

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))  # this checkout's omr_gym
import omr_gym
from harness.cli import Parser, non_negative_float, non_negative_int, positive_int
from omr_gym.cost import SATURATION_TOLERANCE
from omr_gym.info import INFO_KEYS
from omr_gym.paths import Circle, FigureEight, Line, Path, TangentOrientation, WaypointPath
from omr_gym.vector_env import OMRPathFollowVectorEnv

#: Same-step autoreset (final_obs / final_info in the same call), asked for explicitly where
#: the batched env offers a choice of autoreset mode.
SAME_STEP = (
    {"autoreset_mode": "same-step"} if "autoreset_mode" in inspect.signature(OMRPathFollowVectorEnv).parameters else {}
)

NUMERIC_KEYS = tuple(k.name for k in INFO_KEYS if k.name != "path")
VIOLATIONS = ("non-finite", "obs out of space", "wheel limit", "saturated flag")
_EIGHT: list[FigureEight] = []


def eight(orientation: Any) -> Path:
    """The figure eight (built once, ~0.5 s) with the given orientation."""
    if not _EIGHT:
        _EIGHT.append(FigureEight())
    out = FigureEight.__new__(FigureEight)
    out.__dict__.update(_EIGHT[0].__dict__)
    out.orientation = TangentOrientation(orientation) if orientation is not None else _EIGHT[0].orientation
    return out


def random_config(rng: np.random.Generator) -> dict[str, Any]:
    """Keyword arguments of a random valid configuration."""
    u_max = float(rng.uniform(0.02, 1.5))
    kwargs: dict[str, Any] = {
        "u_max": u_max,
        "u_ref": u_max * float(rng.choice([1.0, rng.uniform(0.02, 1.0)])),
        "saturation": str(rng.choice(["none", "clip", "scale", "priority"])),
        "priority_share": float(rng.choice([0.0, 1.0, rng.uniform()])),
        "integrator": str(rng.choice(["euler", "exact"])),
        "observation": str(rng.choice(["errors", "extended"])),
        "dt": float(rng.uniform(0.002, 0.3)),
        "Q": tuple(float(q) for q in rng.uniform(0.0, 2.0, 3)),
        "R": float(rng.uniform(0.0, 1.0)),
        "wheel_penalty": float(rng.choice([0.0, rng.uniform(0.0, 10.0)])),
        "max_distance": float(rng.uniform(0.2, 3.0)),
    }
    if rng.uniform() < 0.5:
        kwargs["robot"] = {
            "wheel_distance": float(rng.uniform(0.05, 0.5)),
            "wheel_angle": float(rng.uniform(0.1, 1.45)),
        }
    if rng.uniform() < 0.5:
        kwargs["q_max"] = float(rng.uniform(0.05, 3.0))
    if rng.uniform() < 0.5:
        kwargs["gains"] = {
            "k1": float(rng.uniform(0.1, 3.0)),
            "k2": float(rng.uniform(0.05, 0.95)),
            "k3": float(rng.uniform(0.5, 20.0)),
            "eps": float(rng.uniform(1e-3, 0.1)),
        }
    return kwargs


def random_path(rng: np.random.Generator, random_curves: bool) -> Any:
    """A Path object (its own orientation) or a spec string."""
    orientation = None if rng.uniform() < 0.5 else float(rng.uniform(-math.pi, math.pi))
    kind = rng.choice(
        ["eight", "circle", "line", "waypoints", "random"]
        if random_curves
        else ["eight", "circle", "line", "waypoints"]
    )
    theta = None if orientation is None else TangentOrientation(orientation)
    if kind == "eight":
        return eight(orientation)
    if kind == "circle":
        return Circle(float(rng.uniform(0.1, 5.0)), center=tuple(rng.uniform(-3, 3, 2)), orientation=theta)
    if kind == "line":
        return Line(
            float(rng.uniform(0.2, 4.0)),
            start=tuple(rng.uniform(-3, 3, 2)),
            heading=float(rng.uniform(-4, 4)),
            orientation=theta,
        )
    if kind == "waypoints":
        n = int(rng.integers(4, 8))
        x = np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 1.5, n - 1))])
        return WaypointPath(np.stack([x, rng.uniform(-0.8, 0.8, n)], axis=-1), orientation=theta)
    return "random"


def random_actions(rng: np.random.Generator, u_max: float, shape: tuple[int, ...]) -> np.ndarray:
    """Actions: a third the bounds and far outside, a third inside, a third around the box."""
    specials = np.array([0.0, u_max, -u_max, 2.0 * u_max, -1e30, 1e30, np.nextafter(u_max, 1.0)])
    kind = rng.integers(0, 3, size=shape)
    values = np.where(
        kind == 0,
        rng.choice(specials, size=shape),
        np.where(kind == 1, rng.uniform(0.0, u_max, shape), rng.uniform(-0.5 * u_max, 1.5 * u_max, shape)),
    )
    return values.astype(rng.choice([np.float32, np.float64]))


class Tally:
    """Counts per env kind, and the first few reproducers."""

    def __init__(self) -> None:
        self.rows: dict[str, Counter] = {"batched": Counter(), "single": Counter()}
        self.seconds: Counter = Counter()
        self.examples: list[str] = []

    def add(self, kind: str, name: str, count: int, where: str) -> None:
        if count:
            self.rows[kind][name] += int(count)
            if name in (*VIOLATIONS, "crashes") and len(self.examples) < 10:
                self.examples.append(f"{kind}: {name} x{count} at {where}")


def check(tally: Tally, kind: str, where: str, cfg, space, obs, reward, info, final_obs=None) -> None:
    """Violations in one (batched or single) step's outputs; arrays have a leading axis."""
    q_max = cfg.robot.q_max
    bad = int(np.sum(~np.isfinite(obs))) + int(np.sum(~np.isfinite(reward)))
    for key in NUMERIC_KEYS:
        if key in info:
            bad += int(np.sum(~np.isfinite(np.asarray(info[key], dtype=float))))
    tally.add(kind, "non-finite", bad, where)
    for o in (obs, final_obs):
        if o is not None:
            outside = (o < space.low) | (o > space.high) | np.isnan(o)
            tally.add(kind, "obs out of space", int(np.sum(np.any(outside, axis=-1))), where)
    commanded = np.abs(np.asarray(info["wheel_speeds_commanded"])).reshape(-1, 3).max(axis=-1)
    applied = np.abs(np.asarray(info["wheel_speeds_applied"])).reshape(-1, 3).max(axis=-1)
    if cfg.saturation.value != "none":
        tally.add(kind, "wheel limit", int(np.sum(applied > q_max * (1.0 + SATURATION_TOLERANCE))), where)
    expected = commanded > q_max * (1.0 + SATURATION_TOLERANCE)
    tally.add(kind, "saturated flag", int(np.sum(np.asarray(info["saturated"]).reshape(-1) != expected)), where)
    tally.add(kind, "saturated steps", int(np.sum(expected)), where)


def step_info(infos: dict[str, Any], done: np.ndarray) -> dict[str, Any]:
    """Each sub-env's step keys: from final_info where it was reset in the same call."""
    if not done.any():
        return infos
    final = infos["final_info"]
    out = {}
    for key in NUMERIC_KEYS:
        top = np.asarray(infos[key])
        mask = done.reshape(done.shape + (1,) * (top.ndim - 1))
        out[key] = np.where(mask, np.asarray(final[key]), top) if key in final else top
    return out


def batched_segment(tally: Tally, rng: np.random.Generator, n: int, steps: int, seed: int) -> int:
    kwargs = random_config(rng)
    random_curves = rng.uniform() < 0.1
    distinct = [random_path(rng, False) for _ in range(int(rng.integers(1, 5)))]  # shared: one law call each
    specs = [distinct[i] for i in rng.integers(0, len(distinct), size=n)]
    if random_curves:  # a few sub-envs draw a curve at every reset (~0.3 s each)
        for i in rng.choice(n, size=min(2, n), replace=False):
            specs[i] = "random"
    max_steps = int(rng.integers(10, 300))
    where = f"batched seed={seed} kwargs={kwargs} max_episode_steps={max_steps}"
    done_steps = 0
    try:
        venv = OMRPathFollowVectorEnv(num_envs=n, paths=specs, max_episode_steps=max_steps, **SAME_STEP, **kwargs)
        cfg, space = venv.config, venv.single_observation_space
        obs, infos = venv.reset(seed=seed)
        check(tally, "batched", where + " (reset)", cfg, space, obs, np.zeros(n), {**infos, **_NO_STEP})
        shape = (n, 1) if rng.uniform() < 0.5 else (n,)
        for t in range(steps):
            actions = random_actions(rng, kwargs["u_max"], shape)
            obs, rewards, terminated, truncated, infos = venv.step(actions)
            done = terminated | truncated
            done_steps += n
            tally.add("batched", "episodes", int(done.sum()), where)
            final_obs = infos["final_obs"][done] if done.any() else None
            check(tally, "batched", f"{where} step {t}", cfg, space, obs, rewards, step_info(infos, done), final_obs)
    except Exception:  # a crash is what is counted
        tally.add("batched", "crashes", 1, f"{where}\n{traceback.format_exc(limit=3)}")
    return done_steps


_NO_STEP = {
    "wheel_speeds_commanded": np.zeros((1, 3)),
    "wheel_speeds_applied": np.zeros((1, 3)),
    "saturated": np.zeros(1, dtype=bool),
}


def single_segment(tally: Tally, rng: np.random.Generator, steps: int, seed: int) -> int:
    kwargs = random_config(rng)
    path = random_path(rng, rng.uniform() < 0.1)
    max_steps = int(rng.integers(10, 300))
    where = f"single seed={seed} path={path!r} kwargs={kwargs} max_episode_steps={max_steps}"
    done_steps = 0
    try:
        env = gym.make(omr_gym.ENV_ID, path=path, max_episode_steps=max_steps, **kwargs)
        cfg, space = env.unwrapped.config, env.observation_space
        obs, info = env.reset(seed=seed)
        actions = random_actions(rng, kwargs["u_max"], (steps, 1))
        for t, action in enumerate(actions):
            obs, reward, terminated, truncated, info = env.step(action)
            done_steps += 1
            check(tally, "single", f"{where} step {t}", cfg, space, obs[None], np.array([reward]), info)
            if terminated or truncated:
                tally.add("single", "episodes", 1, where)
                obs, info = env.reset()
    except Exception:  # a crash is what is counted
        tally.add("single", "crashes", 1, f"{where}\n{traceback.format_exc(limit=3)}")
    return done_steps


def main() -> int:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=1_000_000, help="total env-steps (default: 1000000)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of everything (default: 0)")
    parser.add_argument("--batch", type=positive_int, default=256, help="sub-envs of the batched env (default: 256)")
    parser.add_argument(
        "--segment", type=positive_int, default=200, help="batched steps per configuration (default: 200)"
    )
    parser.add_argument(
        "--single-share",
        type=non_negative_float,
        default=0.02,
        help="share of the env-steps taken by single envs (default: 0.02)",
    )
    args = parser.parse_args()
    if args.steps < 1 or args.batch < 1 or args.segment < 1 or not 0.0 <= args.single_share <= 1.0:
        parser.error("--steps, --batch and --segment must be positive, --single-share in [0, 1]")

    rng = np.random.default_rng(args.seed)
    tally = Tally()
    totals = {"batched": 0, "single": 0}
    segments = Counter()
    start = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        while totals["batched"] + totals["single"] < args.steps:
            seed = int(rng.integers(0, 2**31))
            single_due = totals["single"] < args.single_share * (totals["batched"] + totals["single"] + 1)
            kind = "single" if single_due else "batched"
            t0 = time.perf_counter()
            if kind == "single":
                totals[kind] += single_segment(tally, rng, args.segment, seed)
            else:
                totals[kind] += batched_segment(tally, rng, args.batch, args.segment, seed)
            tally.seconds[kind] += time.perf_counter() - t0
            segments[kind] += 1
    wall = time.perf_counter() - start
    for w in caught:
        tally.rows["all"] = tally.rows.get("all", Counter())
        tally.rows["all"][f"{w.category.__name__}: {w.message}"[:90]] += 1

    columns = ("configs", "env-steps", "episodes", "saturated steps", "crashes", *VIOLATIONS, "seconds", "steps/s")
    print(
        f"soak: --steps {args.steps} --seed {args.seed} --batch {args.batch} --segment {args.segment} "
        f"--single-share {args.single_share}; {platform.processor() or platform.machine()}, "
        f"Python {platform.python_version()}, NumPy {np.__version__}"
    )
    print("| env | " + " | ".join(columns) + " |")
    print("|---|" + "---:|" * len(columns))
    failures = 0
    for kind in ("batched", "single"):
        row = tally.rows[kind]
        failures += row["crashes"] + sum(row[v] for v in VIOLATIONS)
        secs = tally.seconds[kind]
        values = [
            segments[kind],
            totals[kind],
            row["episodes"],
            row["saturated steps"],
            row["crashes"],
            *(row[v] for v in VIOLATIONS),
            f"{secs:.1f}",
            f"{totals[kind] / max(secs, 1e-9):,.0f}",
        ]
        print(f"| {kind} | " + " | ".join(str(v) for v in values) + " |")
    print(f"total: {sum(totals.values())} env-steps in {wall:.1f} s wall")
    warned = tally.rows.get("all", Counter())
    if warned:
        print("warnings (not violations):")
        for message, count in warned.most_common(10):
            print(f"  {count} x {message}")
    if tally.examples:
        print("first reproducers:")
        for example in tally.examples:
            print("  " + example)
    print("RESULT:", "FAIL" if failures else "OK", f"({failures} crashes and violations)")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
