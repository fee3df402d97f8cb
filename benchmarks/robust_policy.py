"""A trained policy against nominal and robust MPC15 under a perturbation, on held-out starts.

    python benchmarks/robust_policy.py [--model models/ppo_dr_omr.zip] [--perturbation realistic]
        [--paths eight,random] [--seeds 50] [--workers 2] [--paper] [--robust]
        [--guard MARGIN[,MARGIN...]] [--mpc-cache FILE] [--json FILE]

Every episode: ``reset(seed=i)`` for i in 0 .. seeds - 1 (training draws from 100000 up),
clip saturation, 1200 steps, through :func:`omr_gym.rollout.rollout`.  The cost is the
true-state cost (minus the sum of the rewards, which the env computes from the true
errors); a violation is a step with ``info["truth"]["saturated"]`` (a commanded wheel over
the TRUE wheel limit).  The policy's env is ``agent.make_env(...)`` (its observation and
history); MPC15 (``agents.mpc``, horizon 15) runs on the nominal model.  ``--robust`` adds
MPC15-robust (``agents.mpc_plant`` with the design delay and motor lag), ``--guard`` the
policy behind :class:`omr_gym.guard.PlantGuardedAgent` with each margin.  Per path and
agent: the mean cost, the ratio to MPC15, the paired difference from MPC15 with its 95 % t
interval over the seeds (:func:`harness.robustness.paired_difference`), and the violations
(mean steps per episode).  ``--paper`` adds the paper scenario (``reset(seed=0,
options={"scenario": "paper"})``: the paper's start, the plant drawn from seed 0, as
``evaluate.py`` without ``--seeds``).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.robustness import paired_difference
from omr_gym import ENV_ID
from omr_gym.rollout import rollout

STEPS = 1200


class _Violations(gym.Wrapper):
    """Counts the steps whose commanded wheels exceed the TRUE limit (``info["truth"]["saturated"]``)."""

    def reset(self, **kwargs: Any) -> Any:
        self.count = 0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self.count += bool(out[4]["truth"]["saturated"])
        return out


#: The MPC references, cached between runs by ``--mpc-cache`` (they do not depend on the model).
MPCS = ("mpc15", "mpc15-robust")


def _episode(job: tuple[str, str, str, str, float, int, bool]) -> dict[str, Any]:
    """One episode of ``who`` on ``path`` from ``reset(seed)``.

    ``who``: ``"mpc15"``, ``"mpc15-robust"``, ``"policy"`` (the zip ``model``) or
    ``"guard:<margin>"`` (the zip behind :class:`omr_gym.guard.PlantGuardedAgent`).
    ``paper``: from the paper's start instead of a random one (the plant is still drawn from
    ``seed``, so that every agent meets the same robot).
    """
    who, model, path, perturbation, scale, seed, paper = job
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    kwargs = {"path": path, "perturbation": perturbation, "perturbation_scale": scale, "max_episode_steps": STEPS}
    agent: Any
    if who == "mpc15":
        from agents.mpc import MPCAgent

        env = gym.make(ENV_ID, **kwargs)
        agent = MPCAgent.from_env(env, horizon=15, jit=path != "random")
    elif who == "mpc15-robust":
        from agents.mpc_plant import PlantMPCAgent, robust_plant

        env = gym.make(ENV_ID, **kwargs)
        cfg = env.unwrapped.config  # type: ignore[attr-defined]
        agent = PlantMPCAgent.from_env(env, horizon=15, plant=robust_plant(cfg.plant, cfg.robot))
    else:
        from agents.policy import PolicyAgent
        from omr_gym.guard import PlantGuardedAgent

        agent = PolicyAgent.load(model)
        env = agent.make_env(**kwargs)
        agent.check_env(env)
        if who.startswith("guard:"):
            agent = PlantGuardedAgent(agent, env.unwrapped.config, float(who.split(":", 1)[1]))  # type: ignore[attr-defined]
    counted = _Violations(env)
    options = {"scenario": "paper"} if paper else None
    episode = rollout(counted, agent, seed=seed, options=options)
    return {"cost": episode.cost, "violations": counted.count, "steps": episode.steps, "terminated": episode.terminated}


def _margins(text: str) -> list[float]:
    """``--guard``'s comma-separated margins, each in [0, 1)."""
    try:
        margins = [float(m) for m in text.split(",") if m.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--guard takes margins like 0,0.02, got {text!r}") from None
    if not margins or any(not 0.0 <= m < 1.0 for m in margins):
        raise argparse.ArgumentTypeError(f"--guard margins must lie in [0, 1), got {text!r}")
    return margins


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
    parser.add_argument("--robust", action="store_true", help="also MPC15-robust (the design delay and motor lag)")
    parser.add_argument(
        "--guard", type=_margins, default=[], help="also the policy behind the plant guard: margins, e.g. 0,0.02"
    )
    parser.add_argument("--mpc-cache", default=None, help="JSON file keeping the MPCs' episodes between runs")
    parser.add_argument("--json", default=None, help="write the results to this JSON file")
    args = parser.parse_args()
    if args.seeds < 1:
        parser.error(f"--seeds must be at least 1, got {args.seeds}")
    paths = args.paths.split(",")
    agents = ["mpc15"] + (["mpc15-robust"] if args.robust else []) + ["policy"] + [f"guard:{m:g}" for m in args.guard]
    cache: dict[str, Any] = {}
    if args.mpc_cache and Path(args.mpc_cache).is_file():
        cache = json.loads(Path(args.mpc_cache).read_text())
    rows: list[tuple[str, list[int]]] = [(p, list(range(args.seeds))) for p in paths]
    if args.paper:
        rows.append(("paper", [0]))  # the paper's start, the plant drawn from seed 0

    def key(who: str, label: str, seed: int) -> str:
        prefix = "" if who == "mpc15" else f"{who}:"  # MPC15's keys as earlier caches wrote them
        return f"{prefix}{args.perturbation}:{args.scale:g}:{label}:{seed}"

    jobs, keys = [], []
    for label, seeds in rows:
        path = "eight" if label == "paper" else label
        for seed in seeds:
            for who in agents:
                if who in MPCS and key(who, label, seed) in cache:
                    continue
                jobs.append((who, args.model, path, args.perturbation, args.scale, seed, label == "paper"))
                keys.append(key(who, label, seed))
    with mp.get_context("spawn").Pool(args.workers) as pool:
        results = pool.map(_episode, jobs, chunksize=4)
    episodes: dict[str, Any] = dict(cache)
    episodes.update(zip(keys, results, strict=True))
    if args.mpc_cache:
        kept = {k: v for k, v in episodes.items() if not k.startswith(("policy:", "guard:"))}
        Path(args.mpc_cache).write_text(json.dumps(kept, indent=1))
    print(
        f"model {args.model}, perturbation {args.perturbation} x {args.scale:g}; machine {platform.machine()}, "
        f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}"
    )
    print(
        "| path | agent | episodes | cost | x MPC15 | diff from MPC15 [95 % CI] | violations / episode | ended early |"
    )
    print("|---|---|---:|---:|---:|---|---:|---:|")
    summary: dict[str, Any] = {}
    for label, seeds in rows:
        reference = [episodes[key("mpc15", label, s)]["cost"] for s in seeds]
        for who in agents:
            runs = [episodes[key(who, label, s)] for s in seeds]
            costs = [r["cost"] for r in runs]
            viol = float(np.mean([r["violations"] for r in runs]))
            ended = sum(bool(r["terminated"]) for r in runs)
            entry = {"cost": float(np.mean(costs)), "violations": viol, "terminated": ended}
            if who != "mpc15":
                entry["paired"] = paired_difference(costs, reference)
            summary.setdefault(label, {})[who] = entry
            interval = ""
            if "paired" in entry:
                d = entry["paired"]
                ci = d["ci95"]
                bounds = f" [{ci[0]:+.4f}, {ci[1]:+.4f}]" if ci else " (one episode)"
                interval = f"{d['mean_difference']:+.4f}{bounds}"
            print(
                f"| {label} | {who} | {len(seeds)} | {entry['cost']:.4f} | {entry['cost'] / np.mean(reference):.4f} | "
                f"{interval} | {viol:.1f} | {ended} |"
            )
    if args.json:
        Path(args.json).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
