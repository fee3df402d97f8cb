"""CPU instructions of each stage of the batched step at N = 256, counted with callgrind.

    python benchmarks/step_stages.py [--calls 1000]

The native batched env of ``benchmarks/vector_env.py`` (figure eight, clip saturation,
same-step autoreset) is stepped 100 times with random actions in [0, 0.4] m/s; then each
stage of its step (the functions the step calls, on that state) is called ``--calls``
times in a loop driven by the builtin ``sum``.  The script runs itself under
``valgrind --tool=callgrind`` with collection switched on only inside ``sum`` and a dump
after each ``sum`` (the last ones are the loops), and prints each stage's instructions
per call, the cost of an empty loop subtracted.  Deterministic (set
``OPENBLAS_NUM_THREADS=1`` and ``PYTHONHASHSEED=0``); needs valgrind on PATH.  ``step`` is
a whole batched step (the time limit is not reached).
"""

from __future__ import annotations

import argparse
import glob
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable

#: The stages in the order they are counted and printed.
STAGES = (
    "empty",
    "step",
    "evaluate",
    "evaluate_law",
    "frame",
    "t_of_s",
    "curve",
    "tracking_errors",
    "control_law",
    "observe",
    "episode_end",
    "advance",
    "stage_cost",
    "step_info",
    "state_info",
    "check_actions",
)


def stages() -> dict[str, Callable[[], object]]:
    """Each stage as a function of no arguments, on the batched env's state after 100 steps."""
    import gymnasium as gym
    import numpy as np

    import omr_gym  # noqa: F401  (registers the env)
    from omr_gym.backend import NUMPY
    from omr_gym.closed_loop import episode_end
    from omr_gym.control_law import control_law, tracking_errors
    from omr_gym.cost import stage_cost
    from omr_gym.dynamics import State, advance, evaluate_law
    from omr_gym.info import step_info
    from omr_gym.observation import observe

    env = gym.make_vec(
        "OMRPathFollow-v0", num_envs=256, vectorization_mode="vector_entry_point", autoreset_mode="same-step"
    ).unwrapped
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(0.0, 0.4, size=(100, 256, 1)).astype(np.float32)
    for a in actions:
        env.step(a)
    cfg, path, ev = env.config, env.paths[0], env._ev
    state = State(env._x, env._y, env._theta, env._s)
    u_R = env._check_actions(actions[0])
    wrapped = path.wrap(env._s)
    t = path.parameter(wrapped)
    moved = advance(state, u_R, ev.law, cfg, env._saturation, env._drive(), NUMPY)
    cost = stage_cost(cfg, ev, u_R, NUMPY)
    return {
        "empty": lambda: None,
        "step": lambda: env.step(actions[1]),
        "evaluate": lambda: env._evaluate(env._groups),
        "evaluate_law": lambda: evaluate_law(state, path, cfg),
        "frame": lambda: path.frame(env._s),
        "t_of_s": lambda: path.parameter(wrapped),
        "curve": lambda: path.curve(t),
        "tracking_errors": lambda: tracking_errors(env._x, env._y, env._theta, ev.frame),
        "control_law": lambda: control_law(ev.x_e, ev.y_e, ev.theta_e, env._theta, ev.frame, cfg.gains, cfg.robot),
        "observe": lambda: observe(cfg, path, ev, env._theta, env._s, env._u_feasible, env._low, env._high, NUMPY),
        "episode_end": lambda: episode_end(cfg, path, ev, env._s),
        "advance": lambda: advance(state, u_R, ev.law, cfg, env._saturation, env._drive(), NUMPY),
        "stage_cost": lambda: stage_cost(cfg, ev, u_R, NUMPY),
        "step_info": lambda: step_info(u_R, ev, moved, cost),
        "state_info": env._state_info,
        "check_actions": lambda: env._check_actions(actions[2]),
    }


def run(calls: int) -> None:
    """Call each stage ``calls`` times inside ``sum`` (what callgrind counts), after a few warm-up calls."""
    functions = stages()
    for name in STAGES:
        f = functions[name]
        for _ in range(10):
            f()
        sum(map(lambda _, f=f: (f(), 0)[1], range(calls)))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--calls", type=int, default=1000, help="calls of each stage (default: 1000)")
    parser.add_argument("--run", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.calls < 1:
        parser.error("--calls must be at least 1")
    if args.run:
        run(args.calls)
        return 0
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not on PATH (apt-get install valgrind)")
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "callgrind.out")
        subprocess.run(
            [
                "valgrind",
                "--tool=callgrind",
                f"--callgrind-out-file={out}",
                "--collect-atstart=no",
                "--toggle-collect=builtin_sum",
                "--dump-after=builtin_sum",
                sys.executable,
                __file__,
                "--run",
                "--calls",
                str(args.calls),
            ],
            capture_output=True,
            text=True,
            check=True,
        )
        # one dump after every sum() of the process (imports call it too): the stages' loops are the last ones
        dumps = sorted(glob.glob(out + ".*"), key=lambda p: int(p.rsplit(".", 1)[1]))[-len(STAGES) :]
        totals = []
        for dump in dumps:
            with open(dump) as f:
                match = re.search(r"^(?:summary|totals): (\d+)", f.read(), re.MULTILINE)
            totals.append(int(match.group(1)) if match else 0)
    counted = totals
    if len(counted) != len(STAGES) or not all(counted):
        print(f"expected {len(STAGES)} dumps with counts, got {counted}", file=sys.stderr)
        return 1
    base = counted[0] / args.calls
    print(f"instructions per call at N = 256 ({args.calls} calls each, an empty loop's {base:,.0f} subtracted)")
    for name, total in zip(STAGES[1:], counted[1:], strict=True):
        print(f"{name:16s} {total / args.calls - base:12,.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
