"""Bytecodes and Python calls per nominal step of the single env, by function.

    python benchmarks/step_bytecodes.py [--steps 10] [--top 15]

Steps ``gym.make("OMRPathFollow-v0").unwrapped`` (the paper preset, u_R = 0.2 m/s) 50 times,
then traces ``--steps`` more with ``sys.settrace`` and opcode events, and prints the bytecodes
executed per step in each function (the ``--top`` largest) with the totals.  Like the
instruction count of ``step_instructions.py`` it does not depend on the machine's load; it
says where the interpreter's work is, not what a bytecode costs (a call to ``math.sin`` or
``np.array`` is one).
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path
from types import FrameType
from typing import Any

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=10, help="steps traced (default: 10)")
    parser.add_argument("--top", type=positive_int, default=15, help="functions listed (default: 15)")
    args = parser.parse_args()
    env = gym.make("OMRPathFollow-v0").unwrapped
    action = np.array([0.2], np.float32)
    env.reset(seed=0)
    for _ in range(50):
        env.step(action)
    opcodes: collections.Counter[tuple[str, str]] = collections.Counter()
    calls = 0

    def trace(frame: FrameType, event: str, arg: Any) -> Any:
        nonlocal calls
        frame.f_trace_opcodes = True
        if event == "call":
            calls += 1
        elif event == "opcode":
            opcodes[(Path(frame.f_code.co_filename).name, frame.f_code.co_name)] += 1
        return trace

    sys.settrace(trace)
    try:
        for _ in range(args.steps):
            env.step(action)
    finally:
        sys.settrace(None)
    total = sum(opcodes.values())
    per_step, calls_per_step = total / args.steps, calls / args.steps
    print(f"python {sys.version.split()[0]}: {per_step:,.0f} bytecodes and {calls_per_step:.0f} Python calls per step")
    print(f"{'bytecodes per step':>18s}  function")
    for (file, name), n in opcodes.most_common(args.top):
        print(f"{n / args.steps:18.0f}  {file}:{name}")


if __name__ == "__main__":
    main()
