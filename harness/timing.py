"""Timing for the benchmark scripts: steps per second, interleaved repeats, medians of per-repeat ratios.

The scripts in ``benchmarks/`` time the project beside a baseline in the same process; these
are the pieces they share, so that every ratio they print is measured and summarised alike.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

__all__ = ["interleaved", "medians", "steps_per_second"]


def steps_per_second(env: Any, action: np.ndarray, steps: int) -> float:
    """Steps per second of a Gymnasium env stepped ``steps`` times with ``action``, reset where an episode ends."""
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def interleaved(cases: Mapping[str, Callable[[], float]], repeats: int) -> dict[str, list[float]]:
    """Each case's measurement ``repeats`` times, the cases one after the other in each repeat (the same load)."""
    rates: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(repeats):
        for name, measure in cases.items():
            rates[name].append(measure())
    return rates


def medians(rates: Mapping[str, list[float]], base: str) -> dict[str, tuple[float, float]]:
    """Each case's median rate and the median of its per-repeat ratios to the case ``base``."""
    reference = rates[base]
    return {
        name: (statistics.median(values), statistics.median(v / b for v, b in zip(values, reference, strict=True)))
        for name, values in rates.items()
    }
