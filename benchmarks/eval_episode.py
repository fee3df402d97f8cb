"""Seconds per evaluation episode, per agent and perturbation: what a grid costs per task.

    python benchmarks/eval_episode.py                         # VC, FS, MPC15 (+ MPC15-oracle), 1200 steps
    python benchmarks/eval_episode.py --agents MPC15,PPO --perturbation nominal,harsh --episodes 5
    python benchmarks/eval_episode.py --ray                   # also a small grid on the pool and on Ray

Each episode is one task of ``evaluate.py``'s grid (harness.grid.run_episode: the agent and
its env built, the MPC compiled, one 60 s rollout from a random start), run in this process
one after the other; the figure is the median over the episodes (seeds 0..N-1).  With
``--ray`` the same small grid also runs on the process pool and on a private local Ray
instance (``--ray-address local``), start-up included, and the results are compared.
docs/scaling.md has the figures of this machine.
"""

from __future__ import annotations

import os
import platform
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.catalogue import UnknownAgentError, agent_spec
from harness.cli import Parser, positive_float, positive_int
from harness.grid import Task, _run_task, run_episode, run_grid
from harness.settings import build_config


def _agents(text: str | None) -> list[str]:
    if text:
        return [a.strip() for a in text.split(",") if a.strip()]
    names = ["VC", "FS", "MPC15"]
    try:
        agent_spec("MPC15-ORACLE", None, "models")
        names.append("MPC15-oracle")
    except UnknownAgentError:
        pass
    return names


def main() -> None:
    parser = Parser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", default=None, help="comma-separated (default VC,FS,MPC15[,MPC15-oracle])")
    parser.add_argument("--perturbation", default="nominal,realistic", help="comma-separated presets")
    parser.add_argument("--episodes", type=positive_int, default=3, help="episodes per agent and preset (seeds 0..N-1)")
    parser.add_argument("--episode-seconds", type=positive_float, default=60.0)
    parser.add_argument("--ray", action="store_true", help="also time a small grid on the pool and on Ray")
    parser.add_argument("--workers", type=positive_int, default=2, help="pool processes / Ray CPUs for --ray")
    args = parser.parse_args()

    print(f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"# load average at start: {os.getloadavg()[0]:.2f}")
    names = _agents(args.agents)
    presets = [p.strip() for p in args.perturbation.split(",") if p.strip()]
    print("| agent | " + " | ".join(f"{p} (s / episode)" for p in presets) + " |")
    print("|---|" + "---:|" * len(presets))
    for name in names:
        cells = []
        for preset in presets:
            config = build_config(
                agents=[name], seeds=args.episodes, episode_seconds=args.episode_seconds, perturbation=preset
            )
            times = []
            for seed in range(args.episodes):
                t0 = time.perf_counter()
                run_episode(config.agents[0], config, seed, keep_trace=False)
                times.append(time.perf_counter() - t0)
            cells.append(f"{statistics.median(times):.2f} ({min(times):.2f}-{max(times):.2f})")
        print(f"| {name} | " + " | ".join(cells) + " |")

    if args.ray:
        config = build_config(agents=names, seeds=args.episodes, episode_seconds=args.episode_seconds)
        tasks = [
            Task(spec, replace(config, perturbation=preset), seed, False)
            for preset in presets
            for spec in config.agents
            for seed in range(args.episodes)
        ]
        t0 = time.perf_counter()
        pool = run_grid(_run_task, tasks, args.workers, progress=False)
        t_pool = time.perf_counter() - t0
        t0 = time.perf_counter()
        ray = run_grid(_run_task, tasks, args.workers, progress=False, ray_address="local")
        t_ray = time.perf_counter() - t0
        same = [a.metrics for a in pool] == [b.metrics for b in ray]
        print(
            f"\n{len(tasks)} episodes on {args.workers} workers: process pool {t_pool:.1f} s, "
            f"Ray (local, start-up included) {t_ray:.1f} s; identical metrics: {same}"
        )
    print(f"# load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
