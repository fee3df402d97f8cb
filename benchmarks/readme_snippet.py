"""The README's training snippet, run as printed, scored against MPC15 on the held-out starts.

    python benchmarks/readme_snippet.py                  # run the snippet, then score its model
    python benchmarks/readme_snippet.py --keep runs/readme_snippet   # keep the folder it ran in

The snippet is the fenced Python block that follows the line ``<!-- readme-snippet -->`` in
README.md ("Training your own agent"), read from the file and run with ``exec`` in a new
namespace, in a fresh folder (it saves its model there), so that what is measured is what
the README prints.  It must leave the trained model in ``model`` (and may leave the recipe
in ``recipe``: its ``env_kwargs["observation"]`` is the observation the model is scored on).

The model is then scored on the held-out suite (reset seeds 0..19 on each of the eight, the
default circle and random curves; 1200-step episodes; the paper's cost;
``harness.baselines.evaluate_controller``), as the raw network and behind the wheel-limit
guard (``PolicyAgent(..., guard=True)``, the project's headline comparison, within the
wheel limit): the ratio of mean episode costs to MPC15's (``harness.baselines.ratios``;
MPC15's costs cached by ``harness.baselines.cached_mpc_reference``, computed once when the
cache is missing), the share of steps that commanded a wheel over q_max (the env clips
those wheels) and the episodes that left the path.  Wall times: the snippet (its training),
the scoring, the MPC reference when it had to be computed, and the total; the snippet's CPU
time too (one thread: about its wall time on an idle machine) and the load average.  docs/benchmarks.md
("The README's training snippet") has the figures and the machine.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from harness.cli import Parser  # noqa: E402  this checkout's harness

#: The line in README.md just above the fenced block this script runs.
MARKER = "<!-- readme-snippet -->"
#: The held-out ratio (within the wheel limit) that the README's snippet must reach.
FLOOR = 1.10


def snippet(readme: Path = ROOT / "README.md") -> str:
    """The Python code of the fenced block that follows :data:`MARKER` in ``readme``.

    Raises:
        ValueError: No marker, or no fenced Python block right after it.
    """
    text = readme.read_text()
    if text.count(MARKER) != 1:
        raise ValueError(f"{readme} must hold the line {MARKER!r} exactly once, found {text.count(MARKER)}")
    match = re.match(r"\s*```python\n(.*?)\n```", text.split(MARKER, 1)[1], re.DOTALL)
    if match is None:
        raise ValueError(f"{readme}: no ```python block right after {MARKER!r}")
    return match.group(1) + "\n"


def run_snippet(code: str, folder: Path) -> dict[str, Any]:
    """Run ``code`` in a new namespace with ``folder`` as the working directory; its namespace."""
    namespace: dict[str, Any] = {"__name__": "__readme__"}
    previous = Path.cwd()
    os.chdir(folder)
    try:
        exec(compile(code, "README.md (readme-snippet)", "exec"), namespace)
    finally:
        os.chdir(previous)
    return namespace


def _line(label: str, result: dict[str, Any], reference: dict[str, Any]) -> str:
    from harness.baselines import ended_early, episodes, ratios, saturated_fraction

    r = ratios(result, reference)
    return (
        f"{label}: {r['held_out']:.3f} x MPC15 (eight {r['eight']:.3f}, circle {r['circle']:.3f}, "
        f"random {r['random']:.3f}); steps over q_max {saturated_fraction(result):.1%}; "
        f"ended early {ended_early(result)} of {episodes(result)}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md", help="the README holding the snippet")
    parser.add_argument(
        "--mpc-cache",
        type=Path,
        default=ROOT / "runs" / "baselines" / "mpc15.json",
        help="MPC15's held-out costs (computed and written when missing; benchmarks/baselines.py's cache)",
    )
    parser.add_argument("--keep", type=Path, default=None, help="run the snippet in this folder and keep it")
    args = parser.parse_args(argv)
    try:
        code = snippet(args.readme)
    except (OSError, ValueError) as error:
        parser.error(str(error))
    if args.keep is not None and args.keep.exists() and not args.keep.is_dir():
        parser.error(f"--keep {args.keep} is not a folder")

    from agents.policy import PolicyAgent
    from harness.baselines import cached_mpc_reference, evaluate_controller, ratios

    start = time.perf_counter()
    cached = args.mpc_cache.is_file()
    reference = cached_mpc_reference(args.mpc_cache)
    mpc_time = time.perf_counter() - start
    print(f"MPC15 reference: {'cached ' + str(args.mpc_cache) if cached else f'computed in {mpc_time:.0f} s'}")

    load_before = os.getloadavg()
    with contextlib.ExitStack() as stack:
        if args.keep is not None:
            args.keep.mkdir(parents=True, exist_ok=True)
            folder = args.keep
        else:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="readme-snippet-")))
        print(f"running README.md's snippet in {folder}:\n{code}", flush=True)
        t0, c0 = time.perf_counter(), time.process_time()
        namespace = run_snippet(code, folder)
        training, cpu = time.perf_counter() - t0, time.process_time() - c0
    load_after = os.getloadavg()
    print(
        f"snippet (training): {training:.0f} s wall, {cpu:.0f} s CPU; load average (1, 5, 15 min) before "
        f"{', '.join(f'{x:.1f}' for x in load_before)}, after {', '.join(f'{x:.1f}' for x in load_after)}",
        flush=True,
    )

    if "model" not in namespace:
        print("readme_snippet: the snippet left no `model` to score", file=sys.stderr)
        return 1
    kwargs = getattr(namespace.get("recipe"), "env_kwargs", {}) or {}
    observation = kwargs.get("observation", "extended")
    t1 = time.perf_counter()
    raw = evaluate_controller(PolicyAgent(namespace["model"], observation), paper=False)
    guarded = evaluate_controller(PolicyAgent(namespace["model"], observation, guard=True), paper=False)
    scoring = time.perf_counter() - t1
    print("held-out suite (reset seeds 0..19 on eight, circle, random; 1200 steps; ratio of mean costs):")
    print("  " + _line("raw network", raw, reference))
    print("  " + _line("within the limit (guarded)", guarded, reference))
    print(f"  constant u_ref: {ratios(reference['constant'], reference)['held_out']:.3f} x MPC15")
    within = ratios(guarded, reference)["held_out"]
    print(f"floor {FLOOR:.2f} x within the limit: {'met' if within <= FLOOR else 'missed'} ({within:.3f})")
    total = time.perf_counter() - start
    print(f"wall time: snippet {training:.0f} s, scoring {scoring:.0f} s, total {total:.0f} s (MPC15 {mpc_time:.0f} s)")
    return 0


if __name__ == "__main__":
    from harness.signals import run_cli

    run_cli("readme_snippet", main)
