"""The figures behind docs/environment.md's "Ranges": the edges of the ranges, measured.

    PYTHONPATH=. python benchmarks/ranges.py [--splines 300] [--episodes 40] [--steps 200] [--seed 0]

(``PYTHONPATH=.`` makes the checkout's ``omr_gym`` the one imported, whatever is installed.)

1. The figure-eight's arc-length map against a / b (b = 1 m): the nodes it sampled the speed
   at, the harmonics it kept, whether it warned that t(s) is not resolved, its build time, how
   far the table that floats read t(s) from lies from the Fourier series (rad, at 4001 arc
   lengths), and how far the path's speed |dc/ds| is from 1 there (by central differences of
   t(s) over 1e-6 of the length).
2. How far cubic splines through waypoints within +-1e6 m reach: the largest |coordinate| of
   ``--splines`` splines (open and closed) through random and adversarial point sets.
3. Episodes at the corners of the ranges: every setting at one end of its range (drawn per
   episode), far reset poses, both saturation regimes, constant and tangent orientations,
   the perturbation fields at their tops; actions across and beyond the action box.  Prints
   the largest |reward|, |observation|, |s|, |x|, |y| and |theta| seen, and how many values
   were not finite (the docs' claim is zero).
"""

from __future__ import annotations

import math
import os
import platform
import time
import warnings
from types import SimpleNamespace

import gymnasium as gym
import numpy as np

import omr_gym
from harness.cli import Parser, non_negative_int, positive_int
from omr_gym.paths import FigureEight, WaypointPath, _FourierMap
from omr_gym.validation import RANGES


def eight_maps(ratios: list[float]) -> None:
    print("figure-eight, b = 1 m: a / b, nodes, harmonics kept, warned, build s, table - series rad, |speed - 1|")
    for ratio in ratios:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            start = time.perf_counter()
            # the constructor refuses a / b outside its range: the map of Eq. 14's curve at (a, b) itself
            shape = SimpleNamespace(a=ratio, b=1.0)

            def speed(t: np.ndarray, shape: SimpleNamespace = shape) -> np.ndarray:
                _, _, dx, dy, _, _ = FigureEight.curve(shape, t)  # type: ignore[arg-type]
                return np.hypot(dx, dy)

            fourier = _FourierMap(speed, FigureEight.period)
            seconds = time.perf_counter() - start
        s = np.linspace(0.0, fourier.length, 4001)
        h = 1e-6 * fourier.length
        table = float(np.max(np.abs(fourier.at(s) - fourier.series(s))))
        slope = (fourier.at(s + h) - fourier.at(s - h)) / (2.0 * h)
        off = float(np.max(np.abs(speed(fourier.at(s)) * slope - 1.0)))
        print(
            f"  {ratio:6g}  {fourier.nodes:6d}  {fourier.k.size:5d}  {bool(caught)!s:5}  {seconds:6.2f}"
            f"  {table:8.1e}  {off:8.1e}"
        )


def spline_reach(count: int, rng: np.random.Generator) -> None:
    bound = RANGES["path coordinate"].high
    worst, built = 0.0, 0
    for trial in range(count):
        n = int(rng.integers(4, 12))
        kind = trial % 3
        if kind == 0:  # anywhere in the box
            pts = rng.uniform(-bound, bound, (n, 2))
        elif kind == 1:  # 1 mm to 1 m apart in x, alternating between the box's edges in y
            pts = np.stack([np.arange(n) * rng.uniform(1e-3, 1.0), rng.choice([-bound, bound], n)], -1)
        else:  # the corners and the centre, jittered by 1 m
            pts = rng.choice([-bound, bound, 0.0], (n, 2)) + rng.uniform(-1.0, 1.0, (n, 2))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                path = WaypointPath(pts, closed=bool(trial % 2))
        except ValueError:  # a cusp or too few distinct points
            continue
        built += 1
        worst = max(worst, float(np.max(np.abs(path.sample(4000)))))
    print(f"splines through points within +-{bound:g} m: {built} built, largest |coordinate| {worst:.3g} m")


def corner_config(rng: np.random.Generator) -> tuple[dict, str, object, dict | None]:
    def end(key: str) -> float:
        r = RANGES[key]
        low = np.nextafter(r.low, math.inf) if r.low_open else r.low
        high = np.nextafter(r.high, -math.inf) if r.high_open else r.high
        return float(rng.choice([low, high]))

    u_max = end("u_max")
    kwargs = {
        "u_max": u_max,
        "u_ref": u_max if rng.random() < 0.5 else RANGES["u_ref"].low,  # both ends of u_ref <= u_max
        "dt": end("dt"),
        "Q": (end("Q"), end("Q"), end("Q")),
        "R": end("R"),
        "wheel_penalty": end("wheel_penalty"),
        "max_distance": end("max_distance"),
        "q_max": end("robot.q_max"),
        "robot": {"wheel_distance": end("robot.wheel_distance"), "wheel_angle": end("robot.wheel_angle")},
        "gains": {name: end(f"gains.{name}") for name in ("k1", "k2", "k3", "eps")},
        "saturation": str(rng.choice(["none", "clip", "scale", "priority"])),
        "integrator": str(rng.choice(["euler", "exact"])),
        "observation": str(rng.choice(["errors", "extended", "extended+history"])),
    }
    if rng.random() < 0.5:
        fields = ("motor_time_constant", "slip", "battery_sag", "geometry_error", "position_noise", "heading_noise")
        kwargs["perturbation"] = {name: end(f"perturbation.{name}") for name in fields}
        kwargs["perturbation"]["delay_steps"] = int(RANGES["perturbation.delay_steps"].high)
    size, edge = RANGES["path size"], RANGES["path coordinate"].high
    path = [
        f"circle:{size.low!r}",
        f"circle:{size.high!r}",
        f"line:{size.high!r}",
        "eight",
        [[0.0, -edge], [1e-3, edge], [2e-3, -edge], [3e-3, edge], [4e-3, -edge]],
    ][int(rng.integers(5))]
    theta_d = [None, "tangent", RANGES["path angle"].high][int(rng.integers(3))]
    pose = RANGES["reset pose x, y"].high
    options = [None, {"pose": (pose, -pose, RANGES["reset pose theta"].high)}, {"scenario": "paper"}][
        int(rng.integers(3))
    ]
    return kwargs, path, theta_d, options


def corner_episodes(episodes: int, steps: int, rng: np.random.Generator) -> None:
    top = {"reward": 0.0, "observation": 0.0, "s": 0.0, "x, y": 0.0, "theta": 0.0}
    bad = total = 0
    for _ in range(episodes):
        kwargs, path, theta_d, options = corner_config(rng)
        env = gym.make(omr_gym.ENV_ID, path=path, theta_d=theta_d, max_episode_steps=steps, **kwargs)
        obs, info = env.reset(seed=int(rng.integers(2**31)), options=options)
        u_max = kwargs["u_max"]
        for _ in range(steps):
            action = np.array([rng.uniform(-0.5, 1.5) * u_max], np.float32)
            obs, reward, terminated, truncated, info = env.step(action)
            total += 1
            values = [reward, *obs, info["s"], *info["pose"], *info["truth"]["pose"]]
            bad += sum(not math.isfinite(float(v)) for v in values) + (not env.observation_space.contains(obs))
            top["reward"] = max(top["reward"], abs(float(reward)))
            top["observation"] = max(top["observation"], float(np.max(np.abs(obs))))
            top["s"] = max(top["s"], abs(float(info["s"])))
            top["x, y"] = max(top["x, y"], float(np.max(np.abs(info["truth"]["pose"][:2]))))
            top["theta"] = max(top["theta"], abs(float(info["truth"]["pose"][2])))
            if terminated or truncated:
                obs, info = env.reset()
    print(f"corner episodes: {episodes}, steps {total}, non-finite or outside the space: {bad}")
    print("  largest |value|: " + ", ".join(f"{k} {v:.3g}" for k, v in top.items()))


def main() -> None:
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--splines", type=positive_int, default=300)
    parser.add_argument("--episodes", type=positive_int, default=40)
    parser.add_argument("--steps", type=positive_int, default=200)
    parser.add_argument("--seed", type=non_negative_int, default=0)
    args = parser.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}")
    rng = np.random.default_rng(args.seed)
    eight_maps([0.15, 0.25, 0.3, 0.4, 0.5, 1.5, 15.0, 20.0, 25.0, 50.0])
    spline_reach(args.splines, rng)
    corner_episodes(args.episodes, args.steps, rng)


if __name__ == "__main__":
    main()
