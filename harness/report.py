"""The paper's Table 1, ours beside it, and a run's files: table1.md, results.json, figures.

:func:`format_table1` prints each cell as ours and, on the paper's setup, "(paper,
relative difference)"; :func:`write_outputs` writes a run's files into its output folder
as one set (:meth:`harness.files.OutputDir.publish`), each stamped with the run's id.
"""

from __future__ import annotations

import os
from typing import Any

from harness.catalogue import PAPER_AGENTS
from harness.files import OutputDir, json_text, machine_description
from harness.grid import EvaluationRun
from harness.settings import EvalConfig
from harness.suites import seeds_text
from omr_gym.config import PAPER

__all__ = [
    "ENTRY_KEYS",
    "FIGURES_GLOB",
    "METRICS",
    "PAPER_TABLE1",
    "describe_setup",
    "format_table1",
    "results_document",
    "table1_document",
    "write_outputs",
]

#: Table 1's rows, in the paper's order.
METRICS = (
    "mse_position",
    "ise_position",
    "mse_orientation",
    "ise_orientation",
    "mse_velocity",
    "ise_velocity",
    "travel_distance",
)
#: Every agent entry of results.json carries these (plus solve times for MPC agents).
ENTRY_KEYS = (*METRICS, "max_wheel_speed", "saturated_steps", "limit_excess", "episode_cost")
#: The figures a run owns in its output folder (others' are removed when it publishes).
FIGURES_GLOB = "figures/*.png"

#: Table 1 of the paper, {metric: {agent: value}}.
PAPER_TABLE1: dict[str, dict[str, float]] = {
    metric: dict(zip(PAPER_AGENTS, values, strict=True))
    for metric, values in {
        "mse_position": (0.0156, 0.0303, 0.0323, 0.0340, 0.0338, 0.0131, 0.0131),
        "ise_position": (18.78, 36.43, 38.80, 40.81, 40.57, 15.74, 15.74),
        "mse_orientation": (0.0027, 0.0045, 0.0085, 0.0027, 0.0029, 0.0033, 0.0033),
        "ise_orientation": (3.25, 5.43, 10.17, 3.29, 3.51, 3.99, 3.99),
        "mse_velocity": (0.0000, 0.0011, 0.0011, 0.0014, 0.0014, 0.0015, 0.0014),
        "ise_velocity": (0.00, 1.30, 1.28, 1.66, 1.63, 1.77, 1.73),
        "travel_distance": (11.3149, 9.8454, 9.7198, 9.6587, 9.6614, 9.7498, 9.8415),
    }.items()
}

# Row label (units of the quantity: the paper labels the squared errors with the error's
# unit) and the number of decimals the paper prints.
ROWS = {
    "mse_position": ("MSE position (m²)", 4),
    "ise_position": ("ISE position (m²)", 2),
    "mse_orientation": ("MSE orientation (rad²)", 4),
    "ise_orientation": ("ISE orientation (rad²)", 2),
    "mse_velocity": ("MSE velocity (m²/s²)", 4),
    "ise_velocity": ("ISE velocity (m²/s²)", 2),
    "travel_distance": ("Travel distance (m)", 4),
}
EXTRA_ROWS = {
    "max_wheel_speed": ("Max applied wheel speed (m/s)", 4),
    "max_wheel_speed_commanded": ("Max commanded wheel speed (m/s)", 4),
    "saturated_steps": ("Violations (steps over q_max)", 0),
    "limit_excess": ("Wheel-limit excess (m/s·s)", 4),
    "episode_cost": ("Episode cost", 3),
    "solve_ms_median": ("MPC solve median (ms)", 2),
    "solve_ms_p99": ("MPC solve p99 (ms)", 2),
    "failures": ("MPC solver failures (steps sent the safe speed)", 1),
}


def _fmt(value: float, decimals: int) -> str:
    if decimals and 1e-12 < abs(value) < 0.5 * 10.0**-decimals:
        return f"{value:.1e}"  # would print as zero at the paper's precision (below 1e-12: round-off)
    return f"{value:.{decimals}f}"


def _rel(ours: float, paper: float) -> str:
    if paper == 0.0:
        return "n/a"
    return f"{100.0 * (ours - paper) / abs(paper):+.1f} %"


def _cell(entry: dict[str, Any], name: str, key: str, decimals: int, with_paper: bool) -> str:
    """One cell: ours (± std), and with ``with_paper`` the paper's value and our difference."""
    if key not in entry:
        return "–"
    text = _fmt(entry[key], decimals)
    if f"{key}_std" in entry:
        text += f" ± {_fmt(entry[key + '_std'], decimals)}"
    ref = PAPER_TABLE1.get(key, {}).get(name)
    if with_paper and ref is not None:
        text += f" ({_fmt(ref, decimals)}, {_rel(entry[key], ref)})"
    return text


def format_table1(entries: dict[str, dict[str, Any]], config: EvalConfig) -> str:
    """Table 1 as Markdown: per cell ours, and on the paper's setup "(paper, relative difference)".

    Args:
        entries: results.json's agent entries, in column order.
        config: the run (whether it is the paper's setup).
    """
    names = list(entries)
    lines = ["| Performance index | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    rows = [(key, label, decimals, config.is_paper_setup) for key, (label, decimals) in ROWS.items()]
    rows += [
        (key, label, decimals, False)
        for key, (label, decimals) in EXTRA_ROWS.items()
        if any(key in entries[n] for n in names)
    ]
    for key, label, decimals, with_paper in rows:
        cells = (_cell(entries[n], n, key, decimals, with_paper) for n in names)
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def describe_setup(config: EvalConfig) -> str:
    """One paragraph: path, start, duration, integration, law details."""
    gains = PAPER.gains
    start = {
        "paper": "the paper's start (-0.75, 0.1) m at s0 = 0 with theta_e(0) = -pi/4 (scenario 'paper')",
        "paper-errors": "the paper's initial error (x_e, y_e, theta_e) placed at s = 0 of this path",
        "random": f"{len(config.seeds)} random starts (env.reset(seed={seeds_text(config.seeds)})); mean ± sample std",
    }[config.start]
    text = (
        f"Path {config.path_label}; start: {start}; {config.episode_seconds:g} s ({config.steps} steps of "
        f"{config.dt} s); explicit Euler, law held over each step; eps = {gains.eps} m; k1 = {gains.k1}, "
        f"k2 = {gains.k2}, k3 = {gains.k3}; u_ref = {PAPER.u_ref} m/s, "
        f"q_max = {PAPER.robot.q_max} m/s."
    )
    if config.is_paper_setup:
        text += " Cells: ours (paper, relative difference)."
    else:
        text += " Not the paper's setup, so the paper's values are not shown."
    return text


def results_document(
    run: EvaluationRun,
    config: EvalConfig,
    command: str,
    elapsed_s: float,
    run_id: str = "",
    figures: list[str] | None = None,
) -> dict[str, Any]:
    """The results.json content.

    Args:
        run: the evaluated entries.
        config: the run's settings.
        command: the command line, for the record.
        elapsed_s: set-up and rollouts, s.
        run_id: the id stamped on every file of the run.
        figures: the figures written with it (relative names).
    """
    agents = {
        name: {
            **entry,
            "saturation": config.spec(name).saturation,
            **(
                {"priority_share": config.spec(name).priority_share}
                if config.spec(name).saturation == "priority"
                else {}
            ),
        }
        for name, entry in run.entries.items()
    }
    return {
        "run_id": run_id,
        "scenario": config.start,
        "path": config.path_label,
        "episode_seconds": config.episode_seconds,
        "steps": config.steps,
        "dt": config.dt,
        "seeds": len(config.seeds),
        "reset_seeds": list(config.seeds),
        "setup": describe_setup(config),
        "command": command,
        "machine": machine_description(),
        "elapsed_s": round(elapsed_s, 2),
        "notes": list(config.notes),
        "figures": list(figures or []),
        "agents": agents,
        "paper_table1": PAPER_TABLE1,
    }


def table1_document(run: EvaluationRun, config: EvalConfig, command: str, elapsed_s: float, run_id: str = "") -> str:
    """The table1.md content: title, setup, the table, notes, command, machine, run id."""
    md = [
        "# Table 1: comparison of strategies for handling the wheel-speed limit",
        "",
        describe_setup(config),
        "",
        format_table1(run.entries, config),
    ]
    if config.notes:
        md += ["Notes:", "", *(f"- {n}" for n in config.notes), ""]
    md += [
        f"Command: `{command}`" if command else "",
        f"Machine: {machine_description()}; set-up and rollouts took {elapsed_s:.1f} s.",
    ]
    if run_id:
        md.append(f"Run: `{run_id}` (the same id as in results.json).")
    return "\n".join([*md, ""])


def _figures(run: EvaluationRun, config: EvalConfig) -> dict[str, bytes]:
    """Every figure of the run as PNG bytes, {relative name: content}."""
    from harness.plotting import figure_png, plot_comparison, plot_episode  # matplotlib: only with figures

    pngs: dict[str, bytes] = {}
    for name, ep in run.episodes.items():
        title = f"{name} on {config.path_label} ({config.start} start), saturation {config.spec(name).saturation_label}"
        assert ep.trace is not None and ep.path is not None, "the first episode keeps its trace"
        pngs[f"figures/{name}.png"] = figure_png(plot_episode(ep.trace, ep.path, ep.robot, title, ep.u_ref))
    runs = {n: (ep.trace, ep.path) for n, ep in run.episodes.items() if ep.trace is not None and ep.path is not None}
    q_max = next(iter(run.episodes.values())).robot.q_max
    pngs["figures/comparison.png"] = figure_png(plot_comparison(runs, q_max, f"All agents on {config.path_label}"))
    return pngs


def write_outputs(
    run: EvaluationRun,
    config: EvalConfig,
    out_dir: str | os.PathLike[str] | OutputDir,
    plots: bool = True,
    command: str = "",
    elapsed_s: float = 0.0,
    run_id: str = "",
) -> list[os.PathLike[str]]:
    """Write one run's results.json, table1.md and figures into ``out_dir``.

    The figures (``plots``) are figures/<agent>.png and figures/comparison.png.

    Everything is drawn and encoded before any file is created; the files are swapped in
    together (:meth:`harness.files.OutputDir.publish`), and figures of an earlier run in
    the folder that this run did not draw (other agents, or ``plots=False``) are removed.

    Returns:
        The files written.
    """
    out = OutputDir.check(out_dir)
    figures = _figures(run, config) if plots else {}
    doc = results_document(run, config, command, elapsed_s, run_id, list(figures))
    files = {
        "results.json": json_text(doc).encode(),
        "table1.md": table1_document(run, config, command, elapsed_s, run_id).encode(),
        **figures,
    }
    return list(out.publish(files, owned=[FIGURES_GLOB]))
