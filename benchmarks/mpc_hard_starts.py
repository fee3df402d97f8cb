"""Hard starts for the MPC expert: does it reach the path from far off, or park the robot?

For each path family the script draws ``--starts`` starts (default 100): s0 uniform on the
path, an offset from the path point at s0 uniform in the disc of radius ``--radius`` (1.4 m)
and a heading error theta_e uniform in (-pi, pi].  Each start is run for 1200 steps (60 s,
clip saturation) with MPC3 and MPC15 and classified at the end of the episode by the
distance sqrt(x_e^2 + y_e^2) from ``info["tracking_errors"]`` and the last u_R:

* ``converged``: the episode ran to the time limit, distance <= 5 cm and u_R > 0;
* ``terminated``: the env ended the episode (robot farther than ``max_distance`` from its
  virtual vehicle);
* ``stalled``: anything else (distance > 5 cm or u_R = 0 at the end).

Families: ``eight`` (the paper's figure-eight, compiled model), ``random`` (``path="random"``,
a new curve per start, ``jit=False``), ``circle`` (``Circle(r)`` with r uniform in
[0.03, 0.1] m per start, ``jit=False``).

    .venv/bin/python benchmarks/mpc_hard_starts.py                        # all families, N = 3, 15
    .venv/bin/python benchmarks/mpc_hard_starts.py --families circle --starts 20
    .venv/bin/python benchmarks/mpc_hard_starts.py --terminal-weight 0 --progress-speed 0   # the paper's problem
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent
from harness.cli import Parser, non_negative_float, non_negative_int, positive_float, positive_int, positive_ints
from omr_gym.paths import Circle, Path

FAMILIES = ("eight", "random", "circle")
STEPS = 1200
TOLERANCE = 0.05  # m, distance to the path at the end of the episode
CIRCLE_RADII = (0.03, 0.1)  # m


class Start(NamedTuple):
    """One start: the family, its index, the circle radius (circles only), pose and s0."""

    family: str
    index: int
    radius: float
    pose: tuple[float, float, float]
    s: float


class Outcome(NamedTuple):
    """The end of one episode."""

    start: Start
    horizon: int
    outcome: str
    distance: float
    u_last: float
    cost: float
    failures: int
    saturated: int


def draw_pose(path: Path, rng: np.random.Generator, radius: float) -> tuple[tuple[float, float, float], float]:
    """A start (pose, s0) around ``path``: offset uniform in the disc, theta_e in (-pi, pi]."""
    s0 = float(rng.uniform(0.0, path.length))
    frame = path.frame(np.array(s0))
    r, angle = radius * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
    theta_e = math.pi - rng.uniform(0.0, 2.0 * math.pi)  # (-pi, pi]
    pose = (float(frame.x) + r * math.cos(angle), float(frame.y) + r * math.sin(angle), float(frame.theta_d) + theta_e)
    return pose, s0


def make_env(family: str, radius: float) -> gym.Env:
    """The env of a family (``radius`` only for circles)."""
    if family == "circle":
        return gym.make("OMRPathFollow-v0", path=Circle(radius), saturation="clip")
    return gym.make("OMRPathFollow-v0", path=family, saturation="clip")


def draw_starts(family: str, count: int, radius: float, seed: int) -> list[Start]:
    """``count`` starts of ``family`` from a generator seeded by ``seed`` and the family."""
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    env = make_env(family, 0.1) if family != "circle" else None
    starts = []
    for i in range(count):
        if env is None:
            r_circle = float(rng.uniform(*CIRCLE_RADII))
            path = Circle(r_circle)
        else:  # path="random" draws the curve from the reset seed: run_start's reset(seed=i) redraws it
            r_circle = 0.0
            env.reset(seed=i)
            path = env.unwrapped.path
        pose, s0 = draw_pose(path, rng, radius)
        starts.append(Start(family, i, r_circle, pose, s0))
    return starts


_AGENTS: dict[tuple, tuple[gym.Env, MPCAgent]] = {}


def _env_and_agent(start: Start, horizon: int, settings: dict[str, Any]) -> tuple[gym.Env, MPCAgent]:
    key = (start.family, start.radius, horizon)
    if key not in _AGENTS:
        env = make_env(start.family, start.radius)
        agent = MPCAgent.from_env(env, horizon=horizon, jit=start.family == "eight", **settings)
        if start.family == "circle":
            _AGENTS.clear()  # one circle per start: keep the cache small
        _AGENTS[key] = (env, agent)
    return _AGENTS[key]


def run_start(start: Start, horizon: int, settings: dict[str, Any]) -> Outcome:
    """One episode of MPC``horizon`` from ``start``."""
    env, agent = _env_and_agent(start, horizon, settings)
    obs, info = env.reset(seed=start.index, options={"pose": start.pose, "s": start.s})
    agent.reset()
    cost, saturated, u, terminated = 0.0, 0, math.nan, False
    for _ in range(STEPS):
        u = agent.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(np.array([u], dtype=np.float32))
        cost -= reward
        saturated += bool(info["saturated"])
        if terminated or truncated:
            break
    x_e, y_e, _ = info["tracking_errors"]
    distance = math.hypot(x_e, y_e)
    if terminated:
        outcome = "terminated"
    elif distance <= TOLERANCE and u > 0:
        outcome = "converged"
    else:
        outcome = "stalled"
    return Outcome(start, horizon, outcome, distance, float(u), cost, agent.stats()["failures"], saturated)


def _run(args: tuple[Start, int, dict[str, Any]]) -> Outcome:
    return run_start(*args)


def report(results: list[Outcome]) -> None:
    """Counts per family and horizon, and the stalled starts."""
    for family in dict.fromkeys(r.start.family for r in results):
        for horizon in sorted({r.horizon for r in results}):
            rs = [r for r in results if r.start.family == family and r.horizon == horizon]
            counts = {k: sum(r.outcome == k for r in rs) for k in ("converged", "terminated", "stalled")}
            ended = [r for r in rs if r.outcome != "terminated"]
            worst = max((r.distance for r in ended), default=math.nan)
            median = float(np.median([r.distance for r in ended])) if ended else math.nan
            print(
                f"{family:7s} MPC{horizon:<3d} {len(rs):4d} starts: {counts['converged']:4d} converged, "
                f"{counts['terminated']:3d} terminated, {counts['stalled']:3d} stalled; "
                f"final distance max {worst * 1e3:7.1f} mm, median {median * 1e3:5.1f} mm; "
                f"episode cost median {np.median([r.cost for r in rs]):7.2f}, max {max(r.cost for r in rs):7.2f}; "
                f"{sum(r.failures for r in rs)} solver failures, {sum(r.saturated for r in rs)} saturated steps"
            )
            for r in rs:
                if r.outcome != "converged":
                    s = r.start
                    print(
                        f"    {r.outcome}: start {s.index} radius {s.radius:.4f} pose "
                        f"({s.pose[0]:.6f}, {s.pose[1]:.6f}, {s.pose[2]:.6f}) s {s.s:.5f}: "
                        f"distance {r.distance:.4f} m, u_R {r.u_last:.4f}, cost {r.cost:.2f}"
                    )


def main(argv: list[str] | None = None) -> int:
    """Run the sweep and print the counts."""
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--families", default=",".join(FAMILIES), help="comma-separated, from eight,random,circle")
    parser.add_argument(
        "--horizons", type=positive_ints, default=(3, 15), help="comma-separated horizons N (default 3,15)"
    )
    parser.add_argument("--starts", type=positive_int, default=100, help="starts per family (default 100)")
    parser.add_argument("--radius", type=positive_float, default=1.4, help="largest start offset in m (default 1.4)")
    parser.add_argument("--seed", type=non_negative_int, default=0, help="seed of the starts (default 0)")
    parser.add_argument(
        "--terminal-weight", type=non_negative_float, default=1.0, help="MPCSettings.terminal_weight (default 1)"
    )
    parser.add_argument(
        "--progress-speed", type=positive_float, default=None, help="MPCSettings.progress_speed (default u_ref/2)"
    )
    parser.add_argument("--jobs", type=positive_int, default=2, help="worker processes (default 2)")
    args = parser.parse_args(argv)
    families = [f for f in args.families.split(",") if f]
    unknown = set(families) - set(FAMILIES)
    if unknown:
        parser.error(f"unknown families {sorted(unknown)}; valid: {FAMILIES}")
    horizons = list(args.horizons)
    settings = {"terminal_weight": args.terminal_weight, "progress_speed": args.progress_speed}
    tasks: list[Any] = [
        (start, h, settings)
        for f in families
        for start in draw_starts(f, args.starts, args.radius, args.seed)
        for h in horizons
    ]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        results = list(pool.map(_run, tasks, chunksize=4))
    print(
        f"{len(tasks)} episodes of {STEPS} steps in {time.perf_counter() - t0:.0f} s "
        f"(offset <= {args.radius} m, seed {args.seed}, settings {settings})"
    )
    report(results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
