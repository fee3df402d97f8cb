"""A trained policy against nominal MPC15 under a perturbation, on held-out starts.

    python benchmarks/robust_policy.py [--model models/ppo_dr_omr.zip] [--perturbation realistic]
        [--paths eight,random] [--seeds 50] [--workers 2] [--paper] [--mpc-cache FILE]

Every episode: ``reset(seed=i)`` for i in 0 .. seeds - 1 (training draws from 100000 up),
clip saturation, 1200 steps, through :func:`omr_gym.rollout.rollout`.  The cost is the
true-state cost (minus the sum of the rewards, which the env computes from the true
errors); a violation is a step with ``info["truth"]["saturated"]`` (a commanded wheel over
the TRUE wheel limit).  The policy's env is ``agent.make_env(...)`` (its observation and
history); MPC15 (``agents.mpc``, horizon 15) runs on the nominal model.  Per path: the mean
costs, the paired difference policy - MPC15 with its 95 % t interval over the seeds, the
ratio, and the violations (mean steps per episode).  ``--paper`` adds the paper scenario
(``reset(seed=0, options={"scenario": "paper"})``: the paper's start, the plant drawn from
seed 0, as ``evaluate.py`` without ``--seeds``).
"""

from __future__ import annotations

import argparse
import json
import math
import multiprocessing as mp
import os
import platform
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from omr_gym import ENV_ID
from omr_gym.rollout import rollout

STEPS = 1200
#: Two-sided 97.5 % quantiles of Student's t for small samples (else the normal's 1.96).
_T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 9: 2.262, 19: 2.093, 29: 2.045, 49: 2.010, 99: 1.984}


class _Violations(gym.Wrapper):
    """Counts the steps whose commanded wheels exceed the TRUE limit (``info["truth"]["saturated"]``)."""

    def reset(self, **kwargs: Any) -> Any:
        self.count = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self.count += bool(out[4]["truth"]["saturated"])
        return out


def _episode(job: tuple[str, str, str, float, int, bool]) -> dict[str, Any]:
    """One episode of ``who`` (``"mpc15"`` or a model zip) on ``path`` from ``reset(seed)``.

    ``paper``: from the paper's start instead of a random one (the plant is still drawn from
    ``seed``, so that the policy and MPC15 meet the same robot).
    """
    who, path, perturbation, scale, seed, paper = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    kwargs = {"path": path, "perturbation": perturbation, "perturbation_scale": scale, "max_episode_steps": STEPS}
    if who == "mpc15":
        from agents.mpc import MPCAgent

        env = gym.make(ENV_ID, **kwargs)
        agent: Any = MPCAgent.from_env(env, horizon=15, jit=path != "random")
    else:
        from agents.policy import PolicyAgent

        agent = PolicyAgent.load(who)
        env = agent.make_env(**kwargs)
        agent.check_env(env)
    counted = _Violations(env)
    options = {"scenario": "paper"} if paper else None
    episode = rollout(counted, agent, seed=seed, options=options)
    return {"cost": episode.cost, "violations": counted.count, "steps": episode.steps, "terminated": episode.terminated}


def _t975(n: int) -> float:
    df = n - 1
    return next((v for k, v in sorted(_T975.items(), reverse=True) if df >= k), 12.706) if df < 120 else 1.96


def paired(policy: list[float], reference: list[float]) -> dict[str, float]:
    """Mean difference policy - reference over paired episodes and its 95 % t interval."""
    d = np.asarray(policy) - np.asarray(reference)
    half = _t975(len(d)) * float(d.std(ddof=1)) / math.sqrt(len(d)) if len(d) > 1 else math.nan
    return {"diff": float(d.mean()), "low": float(d.mean() - half), "high": float(d.mean() + half)}


def main() -> None:
    """Run the comparison and print a Markdown table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="models/ppo_dr_omr.zip")
    parser.add_argument("--perturbation", default="realistic")
    parser.add_argument("--scale", type=float, default=1.0)
    parser.add_argument("--paths", default="eight,random")
    parser.add_argument("--seeds", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--paper", action="store_true", help="also the paper scenario (path eight)")
    parser.add_argument("--mpc-cache", default=None, help="JSON file keeping MPC15's episodes between runs")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    args = parser.parse_args()
    paths = args.paths.split(",")
    cache: dict[str, Any] = {}
    if args.mpc_cache and Path(args.mpc_cache).is_file():
        cache = json.loads(Path(args.mpc_cache).read_text())
    rows: list[tuple[str, list[int]]] = [(p, list(range(args.seeds))) for p in paths]
    if args.paper:
        rows.append(("paper", [0]))  # the paper's start, the plant drawn from seed 0
    jobs, keys = [], []
    for label, seeds in rows:
        path = "eight" if label == "paper" else label
        for seed in seeds:
            key = f"{args.perturbation}:{args.scale:g}:{label}:{seed}"
            if key not in cache:
                jobs.append(("mpc15", path, args.perturbation, args.scale, seed, label == "paper"))
                keys.append(("mpc15", key))
            jobs.append((args.model, path, args.perturbation, args.scale, seed, label == "paper"))
            keys.append(("policy", key))
    with mp.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(_episode, jobs, chunksize=4)
    policy: dict[str, Any] = {}
    for (who, key), result in zip(keys, results, strict=True):
        (cache if who == "mpc15" else policy)[key] = result
    if args.mpc_cache:
        Path(args.mpc_cache).write_text(json.dumps(cache, indent=1))
    print(
        f"model {args.model}, perturbation {args.perturbation} x {args.scale:g}; machine {platform.machine()}, "
        f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}"
    )
    print("| path | episodes | MPC15 cost | policy cost | ratio | diff [95 % CI] | MPC15 viol. | policy viol. |")
    print("|---|---:|---:|---:|---:|---|---:|---:|")
    summary = {}
    for label, seeds in rows:
        ks = [f"{args.perturbation}:{args.scale:g}:{label}:{s}" for s in seeds]
        mc = [cache[k]["cost"] for k in ks]
        pc = [policy[k]["cost"] for k in ks]
        mv = float(np.mean([cache[k]["violations"] for k in ks]))
        pv = float(np.mean([policy[k]["violations"] for k in ks]))
        ci = paired(pc, mc)
        term = sum(policy[k]["terminated"] for k in ks)
        summary[label] = {
            "mpc_cost": float(np.mean(mc)),
            "policy_cost": float(np.mean(pc)),
            **ci,
            "mpc_violations": mv,
            "policy_violations": pv,
            "policy_terminated": term,
        }
        interval = f" [{ci['low']:+.4f}, {ci['high']:+.4f}]" if len(ks) > 1 else " (one episode: no interval)"
        print(
            f"| {label} | {len(ks)} | {np.mean(mc):.4f} | {np.mean(pc):.4f} | {np.mean(pc) / np.mean(mc):.4f} | "
            f"{ci['diff']:+.4f}{interval} | {mv:.1f} | {pv:.1f} |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
