"""The plant-aware MPCs on a perturbed robot: episode cost, wheel-limit violations, solve times.

    python benchmarks/mpc_plant.py [--preset realistic] [--paths eight,random] [--seeds 0:20]
        [--agents MPC15,MPC15-oracle,MPC15-robust] [--margins 0,0.03,0.06] [--seconds 60]

Each agent drives one episode per (path, seed) of ``OMRPathFollow-v0`` with
``perturbation=<preset>`` (clip saturation, random start ``reset(seed=i)``, ``--seconds``
long).  Per agent and path it prints the mean episode cost (minus the reward sum: the cost
of the TRUE state), the mean number of steps at which a commanded wheel exceeded the TRUE
limit (``info["truth"]["saturated"]``), the episodes that left the path, and the median and
p99 solve time over all steps.  ``--margins`` adds one robust agent per wheel-limit margin
(``MPC15-robust@0.03``): how the margins of ``agents.mpc_plant.ROBUST_MARGINS`` were chosen,
on training seeds (``--seeds 1000:1020``), never the evaluation seeds 0..49.
See docs/mpc.md, "The plant-aware MPC".
"""

from __future__ import annotations

import argparse
import os
import time

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc_plant import PlantMPCAgent, robust_plant
from harness.catalogue import agent_spec, make_agent
from harness.cli import Parser, non_negative_int, positive_float, positive_int
from omr_gym.info import TRUTH_KEY


def build(name: str, env: gym.Env, horizon: int):
    """An agent by catalogue name, or ``MPC<h>-robust@<margin>`` for a margin sweep."""
    if "@" in name:
        _, margin = name.split("@")
        cfg = env.unwrapped.config  # type: ignore[attr-defined]
        plant = robust_plant(cfg.plant, cfg.robot, margin=float(margin))
        return PlantMPCAgent.from_env(env, horizon=horizon, plant=plant)
    return make_agent(agent_spec(name.upper(), None, "models"), env)


def episode(env: gym.Env, agent, seed: int) -> dict[str, float]:
    """One episode: cost, violation steps, steps, off path, solve times (ms)."""
    obs, info = env.reset(seed=seed)
    agent.reset()
    cost, violations, steps, done = 0.0, 0, 0, False
    while not done:
        u = agent.act(obs, info)
        obs, reward, terminated, truncated, info = env.step(np.array([u]))
        cost -= float(reward)
        violations += bool(info[TRUTH_KEY]["saturated"])
        steps += 1
        done = terminated or truncated
    stats = agent.stats()
    return {
        "cost": cost,
        "violations": violations,
        "steps": steps,
        "off_path": bool(info.get("off_path")),
        "failures": stats["failures"],
        "solve_ms": agent.solve_times_ms.tolist(),
        "solve_cpu_ms": list(agent._solve_cpu_ms),  # the thread's CPU time: without time lost to other jobs
    }


def _seed_range(text: str) -> range:
    """``first:stop`` as the reset seeds first..stop-1 (at least one)."""
    first, _, stop = text.partition(":")
    try:
        seeds = range(non_negative_int(first), non_negative_int(stop))
    except argparse.ArgumentTypeError:
        seeds = range(0)
    if not seeds:
        raise argparse.ArgumentTypeError(f"must be first:stop with 0 <= first < stop, got {text!r}")
    return seeds


def main() -> None:
    """Run the grid and print one line per agent and path."""
    p = Parser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="realistic")
    p.add_argument("--paths", default="eight,random")
    p.add_argument("--seeds", type=_seed_range, default=range(20), help="first:stop (stop excluded)")
    p.add_argument("--agents", default="MPC15,MPC15-oracle,MPC15-robust")
    p.add_argument("--margins", default="", help="comma-separated robust margins to sweep")
    p.add_argument("--seconds", type=positive_float, default=60.0)
    p.add_argument("--horizon", type=positive_int, default=15)
    a = p.parse_args()
    first, stop = a.seeds.start, a.seeds.stop
    names = [n for n in a.agents.split(",") if n]
    names += [f"MPC{a.horizon}-robust@{m}" for m in a.margins.split(",") if m]
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    print(f"preset {a.preset}, seeds {first}..{stop - 1}, {a.seconds:g} s episodes, load average {load}")
    print(
        "| path | agent | mean cost | violation steps (mean) | off path | failures "
        "| solve ms median | p99 | CPU ms median | CPU p99 |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for path in a.paths.split(","):
        for name in names:
            env = gym.make(
                "OMRPathFollow-v0",
                path=path,
                perturbation=a.preset,
                saturation="clip",
                max_episode_steps=round(a.seconds / 0.05),
            )
            agent = build(name, env, a.horizon)
            t0 = time.perf_counter()
            rows = [episode(env, agent, seed) for seed in range(first, stop)]
            times = np.concatenate([np.asarray(r["solve_ms"], dtype=float) for r in rows])
            cpu = np.concatenate([np.asarray(r["solve_cpu_ms"], dtype=float) for r in rows])
            print(
                f"| {path} | {name} | {np.mean([r['cost'] for r in rows]):.3f} "
                f"| {np.mean([r['violations'] for r in rows]):.1f} "
                f"| {sum(r['off_path'] for r in rows)} | {sum(r['failures'] for r in rows)} "
                f"| {np.median(times):.2f} | {np.percentile(times, 99):.2f} "
                f"| {np.median(cpu):.2f} | {np.percentile(cpu, 99):.2f} |"
                f"  ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
            env.close()


if __name__ == "__main__":
    main()
