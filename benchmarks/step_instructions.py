"""CPU instructions per env step, counted with callgrind: the deterministic figure beside the wall clock.

    python benchmarks/step_instructions.py [--env omr] [--steps 5000]

``--env``: ``omr`` (the paper preset through ``gym.make("OMRPathFollow-v0")``),
``pendulum`` (``gym.make("Pendulum-v1")``, the baseline), a perturbation preset
(``mild``, ``realistic``, ``harsh``) or ``batched`` (the native batched env at N = 256 with
same-step autoreset and random actions in [0, 0.4] m/s, as in ``benchmarks/vector_env.py``;
a step is then a batched step: use ``--steps 250``).  The script runs itself under
``valgrind --tool=callgrind`` twice, for ``--steps`` and for a fifth of them, and prints the
difference of the two instruction counts divided by the difference of the step counts:
the instructions of one step (resets included, every 1200 steps by the time limit),
without the interpreter's start-up and imports.  Unlike steps per second it does not
depend on the machine's load.  Needs valgrind on PATH.  Set ``OPENBLAS_NUM_THREADS=1`` and
``PYTHONHASHSEED=0`` for counts that repeat to a few instructions.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys

from harness.cli import Parser, positive_int


def run_steps(env_name: str, steps: int) -> None:
    """Step the env ``steps`` times (what callgrind counts)."""
    import gymnasium as gym
    import numpy as np

    import omr_gym  # noqa: F401  (registers the env)

    if env_name == "batched":  # the native batched env of vector_env.py: one step moves 256 robots
        batched = gym.make_vec(
            "OMRPathFollow-v0", num_envs=256, vectorization_mode="vector_entry_point", autoreset_mode="same-step"
        )
        batched.reset(seed=0)
        actions = np.random.default_rng(0).uniform(0.0, 0.4, size=(steps, 256, 1)).astype(np.float32)
        for a in actions:
            batched.step(a)
        return
    if env_name == "pendulum":
        env, action = gym.make("Pendulum-v1"), np.array([0.5], np.float32)
    else:
        kwargs = {} if env_name == "omr" else {"perturbation": env_name}
        env, action = gym.make("OMRPathFollow-v0", **kwargs), np.array([0.2], np.float32)
    env.reset(seed=0)
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            env.reset()


def count(env_name: str, steps: int) -> int:
    """The instructions callgrind counts for a run of ``steps`` steps (start-up included)."""
    command = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, __file__]
    result = subprocess.run(
        [*command, "--run", "--env", env_name, "--steps", str(steps)], capture_output=True, text=True, check=True
    )
    match = re.search(r"Collected : (\d+)", result.stderr)
    if match is None:
        raise RuntimeError(f"no instruction count in callgrind's output: {result.stderr[-500:]}")
    return int(match.group(1))


def main() -> int:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="omr", help="omr, pendulum, batched or a perturbation preset (default: omr)")
    parser.add_argument("--steps", type=positive_int, default=5000, help="steps of the long run (default: 5000)")
    parser.add_argument("--run", action="store_true", help=argparse.SUPPRESS)  # the counted child
    args = parser.parse_args()
    if args.steps < 5:
        parser.error(f"--steps must be at least 5, got {args.steps}")
    if args.run:
        run_steps(args.env, args.steps)
        return 0
    if shutil.which("valgrind") is None:
        parser.error("valgrind is not on PATH (apt-get install valgrind)")
    short = args.steps // 5
    per_step = (count(args.env, args.steps) - count(args.env, short)) / (args.steps - short)
    print(f"{args.env}: {per_step:,.0f} instructions per step ({args.steps} and {short} steps)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
