"""Evaluate forward-velocity agents on OMRPathFollow-v0 and reproduce the paper's Table 1.

    python evaluate.py                       # the paper's scenario, all agents, results/
    python evaluate.py --agents NC,VC --episode-seconds 10 --no-plots --out /tmp/quick
    python evaluate.py --path circle --seeds 10 --workers 2
    python evaluate.py --perturbation realistic,harsh --path eight,random --seeds 20 --workers 2
    python evaluate.py --sweep --agents MPC15,FS --seeds 10 --out docs
    python evaluate.py --seeds 10 --ray-address auto     # on a running Ray cluster (docs/scaling.md)
    python evaluate.py --policy my_ppo.zip --agents MPC15 --seeds 7000-7019
    python evaluate.py --agent Mine=mypkg.mymod:make --suite heldout --workers 2

Four reports: Table 1 (table1.md, results.json, figures/) by default; the robustness table
(robustness_table.md / .json) with --perturbation, --perturbation-scale, --reference or several
paths; the scale sweep (robustness_sweep.md / .json, figures/robustness_sweep.png) with --sweep;
the scores (results.json, scores.md) with --policy, --agent or --suite: any SB3 zip or Python
controller beside MPC15, ranked within the wheel limit (behind the guard when it breaks the
limit) and raw, with the violations and the limit excess (docs/reproduction.md).

The library is the harness package: evaluation (this command line), catalogue (agents by name),
settings (validated options), grid (rollouts, the process pool), ray_backend (Ray), report
(Table 1, results.json), robustness (the robustness table and sweep), scores (the --policy /
--agent report), suites (named starts, the --seeds grammar), controllers (module:callable),
ranking (within the limit and raw), files (atomic writes),
plotting, and signals (stopping on SIGINT and SIGTERM).

Exit status: 0 done; 1 a rollout failed or the Ray cluster could not be reached (nothing
written), or --out could not take the files (kept in a folder the message names); 2 bad input
(before any rollout, nothing written); 130 Ctrl-C (SIGINT), 143 SIGTERM (nothing written).
"""

from harness.signals import run_cli  # the standard library only: installed before the heavy imports


def main(argv: list[str] | None = None) -> int:
    from harness.evaluation import main as evaluate  # NumPy, CasADi, torch: after the signal handling

    return evaluate(argv)


if __name__ == "__main__":
    run_cli("evaluate.py", main)
