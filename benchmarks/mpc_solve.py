"""Per-step solve time of the MPC expert against a plain ipopt baseline on the same problems.

For each horizon the MPC agent drives one paper-scenario episode (clip saturation, 60 s,
1200 steps), timing every solve (``agent.stats()``) and recording the state it solved for
and its optimal cost.  The baseline then solves the SAME problems, state by state: ipopt on
the NLP written plainly in MX (the law once per predicted state, ``agents.mpc.reference_nlp``),
default options (output silenced), no warm start (initial guess u_ref on every input).

Prints median / p99 solve times in ms, the speed-up at the median and the largest relative
difference of the optimal cost, |J_mpc - J_ipopt| / |J_ipopt|.

    .venv/bin/python benchmarks/mpc_solve.py                 # N = 3 and 15, full episodes
    .venv/bin/python benchmarks/mpc_solve.py --horizons 15 --steps 400
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import casadi as ca
import gymnasium as gym
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import omr_gym  # noqa: F401  (registers the env)
from agents.mpc import MPCAgent, reference_nlp
from harness.cli import Parser, non_negative_int, positive_int, positive_ints


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def run_mpc(horizon: int, steps: int, **settings):
    env = gym.make("OMRPathFollow-v0", saturation="clip")
    agent = MPCAgent.from_env(env, horizon=horizon, **settings)
    obs, info = env.reset(options={"scenario": "paper"})
    t0 = time.perf_counter()
    _ = agent.model  # build (and compile) before the clock starts
    build = time.perf_counter() - t0
    agent.reset()
    states, costs, saturated = [], [], 0
    for _ in range(steps):
        states.append(np.array([*info["pose"], info["s"]]))
        action = agent.act(obs, info)
        costs.append(agent.last_solution.cost if agent.last_solution is not None else np.nan)
        obs, _, terminated, truncated, info = env.step(action)
        saturated += bool(info["saturated"])
        if terminated or truncated:
            break
    solve_ms = agent.solve_times_ms
    return env, agent, np.array(states), np.array(costs), solve_ms, build, saturated


def run_baseline(env, horizon: int, states: np.ndarray, **ipopt_options):
    nlp = reference_nlp(env, horizon, sym=ca.MX)
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    opts.update({f"ipopt.{k}": v for k, v in ipopt_options.items()})
    solver = ca.nlpsol("baseline", "ipopt", {k: nlp[k] for k in ("x", "p", "f", "g")}, opts)
    bounds = {k: nlp[k] for k in ("lbx", "ubx", "lbg", "ubg")}
    x0 = np.full(horizon, env.unwrapped.config.u_ref)
    times, costs, ok = [], [], []
    for state in states:
        t0 = time.perf_counter()
        res = solver(x0=x0, p=state, **bounds)
        times.append(1e3 * (time.perf_counter() - t0))
        costs.append(float(res["f"]))
        ok.append(bool(solver.stats()["success"]))
    return np.array(times), np.array(costs), np.array(ok)


def main(argv=None) -> int:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--horizons", type=positive_ints, default=(3, 15), help="comma-separated horizons N (default 3,15)"
    )
    parser.add_argument("--steps", type=positive_int, default=1200, help="episode steps (default 1200 = 60 s)")
    parser.add_argument("--no-jit", action="store_true", help="run the MPC model on CasADi's virtual machine")
    parser.add_argument(
        "--tight-every",
        type=non_negative_int,
        default=1,
        help="also solve every k-th state with a tight ipopt (tol 1e-12, no bound relaxation); 0: skip",
    )
    args = parser.parse_args(argv)
    print(
        f"machine: {os.cpu_count()} cores, {cpu_model()}, load average {os.getloadavg()[0]:.2f}; "
        f"casadi {ca.__version__}, numpy {np.__version__}"
    )
    worst_ratio, worst_rel = np.inf, 0.0
    for horizon in args.horizons:
        env, agent, states, costs, t_mpc, build, saturated = run_mpc(horizon, args.steps, jit=not args.no_jit)
        stats = agent.stats()
        t_base, c_base, ok = run_baseline(env, horizon, states)
        # Where the robot is on the path at u_ref the optimal cost is ~1e-9 and ipopt's default
        # tolerance (1e-8, bounds relaxed by 1e-8) leaves an absolute error ~1e-13: relative
        # differences are compared where J >= 1e-6 and against a tight ipopt everywhere.
        rel = np.abs(costs - c_base) / np.maximum(np.abs(c_base), 1e-300)
        big = np.abs(c_base) >= 1e-6
        ratio = np.median(t_base) / np.median(t_mpc)
        worst_ratio, worst_rel = min(worst_ratio, ratio), max(worst_rel, float(np.max(rel[big])))
        print(
            f"\nN = {horizon}: {len(states)} steps, model build {build:.2f} s (jit {agent.model.jit}), "
            f"{stats['failures']} MPC failures, {saturated} saturated steps"
        )
        print(
            f"  MPC (sqp)      median {np.median(t_mpc):7.3f} ms   p99 {np.percentile(t_mpc, 99):7.3f} ms   "
            f"max {np.max(t_mpc):7.3f} ms   iterations mean {stats['iterations_mean']:.2f}"
        )
        print(
            f"  MPC CPU time   median {stats['solve_cpu_ms_median']:7.3f} ms   p99 {stats['solve_cpu_ms_p99']:7.3f} ms"
            "   (the thread's own time: without time lost to other processes)"
        )
        print(
            f"  ipopt baseline median {np.median(t_base):7.3f} ms   p99 {np.percentile(t_base, 99):7.3f} ms   "
            f"max {np.max(t_base):7.3f} ms   {int(np.sum(~ok))} unsuccessful"
        )
        p99_ratio = np.percentile(t_base, 99) / np.percentile(t_mpc, 99)
        print(f"  speed-up at the median {ratio:.1f}x, at p99 {p99_ratio:.1f}x")
        print(
            f"  optimal cost vs baseline: max relative difference {np.max(rel[big]):.2e} on the {int(np.sum(big))} "
            f"steps with J >= 1e-6, {np.max(rel):.2e} on all (max absolute {np.max(np.abs(costs - c_base)):.1e}); "
            f"MPC cost <= baseline's + 1e-12 on {np.mean(costs <= c_base + 1e-12) * 100:.1f} % of the steps"
        )
        if args.tight_every > 0:
            sel = np.arange(0, len(states), args.tight_every)
            _, c_tight, ok_t = run_baseline(env, horizon, states[sel], tol=1e-12, bound_relax_factor=0.0)
            rel_t = np.abs(costs[sel] - c_tight) / np.abs(c_tight)
            worst_rel = max(worst_rel, float(np.max(rel_t)))
            print(
                f"  optimal cost vs tight ipopt (tol 1e-12, bound_relax_factor 0) on {len(sel)} states: "
                f"max relative difference {np.max(rel_t):.2e} (all steps), {int(np.sum(~ok_t))} unsuccessful"
            )
    print(f"\nworst speed-up at the median {worst_ratio:.1f}x, worst relative cost difference {worst_rel:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
