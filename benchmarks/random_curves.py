"""Cost and distribution of ``random_closed_curve``, and a batched reset on random curves.

    PYTHONPATH=. python benchmarks/random_curves.py [--seeds 2000] [--timing-seeds 200]
        [--num-envs 256] [--repeats 5] [--save FILE.npz] [--compare FILE.npz]

(``PYTHONPATH=.`` makes the checkout's ``omr_gym`` the one imported, whatever is installed.)

Prints the median time of one ``random_closed_curve(seed)`` over ``--timing-seeds`` seeds
(each seed timed ``--repeats`` times, the median per seed, then the median over seeds), the
median wall time of ``reset(seed=0)`` of ``gym.make_vec("OMRPathFollow-v0", num_envs=256,
vectorization_mode="vector_entry_point", path="random")``, and statistics of the curves of
seeds 0 .. ``--seeds`` - 1: arc length, max |kappa| (the largest of 20001 samples evenly
spaced in arc length, the same estimate for every version of the code), the number of
Fourier terms of t(s), and the number of draws per curve (read from the generator's
position, so it does not depend on how the code counts its attempts).

``--save`` writes the per-seed figures and frame samples at 16 arc lengths to an ``.npz``
file; ``--compare`` reads such a file (written by another version of the code) and prints
the largest differences, seed by seed; ``--seeds 0`` times only.  Floors: <= 1 ms per
curve, reset < 0.3 s.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int
from omr_gym.paths import random_closed_curve

#: Doubles a rejection-loop attempt takes from the generator: radius, 2 x 3 amplitudes, scale.
DRAWS_PER_ATTEMPT = 8
#: Arc-length fractions of the frame samples saved for ``--compare``.
FRACTIONS = np.linspace(0.0, 1.0, 16, endpoint=False) + 0.013


def attempts(seed: int) -> tuple[object, int]:
    """The curve of ``seed`` and the attempts it took (from the generator's position)."""
    rng = np.random.default_rng(seed)
    curve = random_closed_curve(rng)
    marker = rng.random()
    stream = np.random.default_rng(seed).random(DRAWS_PER_ATTEMPT * 101 + 1)
    hits = np.nonzero(stream == marker)[0]
    draws = int(hits[0]) if hits.size else -1
    return curve, draws // DRAWS_PER_ATTEMPT if draws % DRAWS_PER_ATTEMPT == 0 else -1


def per_seed(seeds: int) -> dict[str, np.ndarray]:
    """Per-seed length, sampled max |kappa|, series terms, attempts and frame samples."""
    out: dict[str, list] = {"length": [], "max_kappa": [], "terms": [], "attempts": [], "frames": []}
    for seed in range(seeds):
        curve, n = attempts(seed)
        s = np.linspace(0.0, curve.length, 20001)
        out["length"].append(curve.length)
        out["max_kappa"].append(float(np.max(np.abs(curve.frame(s).kappa))))
        out["terms"].append(len(curve._map.k))
        out["attempts"].append(n)
        out["frames"].append(np.array(curve.frame(FRACTIONS * curve.length)[:4]))
    return {k: np.array(v) for k, v in out.items()}


def describe(name: str, values: np.ndarray, fmt: str = "8.4f") -> str:
    p = np.percentile(values, [0, 5, 50, 95, 100])
    return (
        f"{name:<22} mean {values.mean():{fmt}}  min {p[0]:{fmt}}  p5 {p[1]:{fmt}}  "
        f"p50 {p[2]:{fmt}}  p95 {p[3]:{fmt}}  max {p[4]:{fmt}}"
    )


def time_curves(seeds: int, repeats: int) -> float:
    """Median over seeds of the median over repeats of one ``random_closed_curve(seed)``, in ms."""
    per = []
    for seed in range(seeds):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            random_closed_curve(seed)
            times.append(time.perf_counter() - start)
        per.append(statistics.median(times))
    return 1e3 * statistics.median(per)


def time_reset(num_envs: int, repeats: int) -> tuple[float, float, float]:
    """(construction, median reset(seed=0) wall time, its median CPU time) in s of the batched
    env on random curves; the CPU time of this process is less disturbed by other jobs."""
    start = time.perf_counter()
    env = gym.make_vec("OMRPathFollow-v0", num_envs=num_envs, vectorization_mode="vector_entry_point", path="random")
    build = time.perf_counter() - start
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        env.reset(seed=0)
        wall.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    env.close()
    return build, statistics.median(wall), statistics.median(cpu)


def compare(now: dict[str, np.ndarray], path: str) -> None:
    before = np.load(path)
    n = min(len(before["length"]), len(now["length"]))
    same = before["attempts"][:n] == now["attempts"][:n]
    print(f"compared with {path} over {n} seeds:")
    print(f"  seeds with the same number of draws      {int(same.sum())} / {n}")
    d_len = np.abs(before["length"][:n] - now["length"][:n])
    print(f"  max |length difference|                  {d_len[same].max():.3e} m")
    d_frame = np.abs(before["frames"][:n] - now["frames"][:n])[same]
    d_frame[:, 2] = np.abs(np.angle(np.exp(1j * d_frame[:, 2])))
    for i, name in enumerate(("x", "y", "phi", "kappa")):
        unit = ("m", "m", "rad", "1/m")[i]
        print(f"  max |{name:<5} difference| at 16 arc lengths  {d_frame[:, i].max():.3e} {unit}")
    d_k = np.abs(before["max_kappa"][:n] - now["max_kappa"][:n])
    print(f"  max |sampled max|kappa| difference|      {d_k[same].max():.3e} 1/m")
    longer = now["terms"][:n] > before["terms"][:n]
    shorter = now["terms"][:n] < before["terms"][:n]
    print(
        f"  series terms: {int(longer.sum())} seeds longer, {int(shorter.sum())} shorter, "
        f"{n - int(longer.sum()) - int(shorter.sum())} the same"
    )


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=positive_int, default=2000, help="seeds for the statistics (default: 2000)")
    parser.add_argument("--timing-seeds", type=positive_int, default=200, help="seeds timed (default: 200)")
    parser.add_argument(
        "--num-envs", type=positive_int, default=256, help="sub-envs of the batched reset (default: 256)"
    )
    parser.add_argument("--repeats", type=positive_int, default=5, help="repeats per timing (default: 5)")
    parser.add_argument("--save", help="write the per-seed figures to this .npz file")
    parser.add_argument("--compare", help="compare with per-seed figures saved by --save")
    args = parser.parse_args()

    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, python {platform.python_version()}, "
        f"numpy {np.__version__}, load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"random_closed_curve: median {time_curves(args.timing_seeds, args.repeats):.3f} ms per curve "
        f"({args.timing_seeds} seeds, median of {args.repeats} each)"
    )
    build, reset, reset_cpu = time_reset(args.num_envs, args.repeats)
    print(
        f"make_vec(num_envs={args.num_envs}, path='random'): construction {build:.3f} s (with imports), "
        f"reset(seed=0) median {reset:.3f} s wall, {reset_cpu:.3f} s CPU over {args.repeats}"
    )
    if args.seeds <= 0:
        return
    stats = per_seed(args.seeds)
    tries = stats["attempts"]
    print(f"statistics over seeds 0..{args.seeds - 1}:")
    print(describe("length [m]", stats["length"]))
    print(describe("max |kappa| [1/m]", stats["max_kappa"]))
    print(describe("Fourier terms of t(s)", stats["terms"].astype(float), "8.1f"))
    print(
        f"{'attempts per curve':<22} mean {tries.mean():8.4f}  max {tries.max()}  "
        f"rejected draws {int((tries - 1).sum())} of {int(tries.sum())} "
        f"({100.0 * (tries - 1).sum() / tries.sum():.2f} %)"
    )
    if args.save:
        np.savez(args.save, **stats)
        print(f"per-seed figures written to {args.save}")
    if args.compare:
        compare(stats, args.compare)


if __name__ == "__main__":
    main()
