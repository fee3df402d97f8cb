"""Figures of evaluated episodes, laid out like the paper's Figs. 6-8, and a comparison figure.

Every figure is a :class:`matplotlib.figure.Figure` drawn on the Agg canvas (no pyplot, no
display).  The robot snapshots use :func:`omr_gym.render.draw_robot`, the same drawing as
the env's renderer.  Wheel speeds, body velocities and u_R are held over each sampling
period (zero-order hold), so they are drawn as steps; errors are samples.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from harness.files import write_text_atomic
from omr_gym.paths import Path
from omr_gym.render import VIRTUAL_COLOR, draw_robot, plot_path
from omr_gym.robot import RobotParams

__all__ = ["SNAPSHOT_PERIOD", "figure_png", "plot_comparison", "plot_episode", "save_figure"]

SNAPSHOT_PERIOD = 4.0  # s between robot snapshots (the paper's figures)
WHEEL_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c")


def _figure(width: float, height: float):
    # matplotlib is imported only when a figure is drawn (evaluate.py --no-plots never does)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _snapshot_indices(t: np.ndarray, period: float) -> np.ndarray:
    marks = np.arange(0.0, t[-1] + 1e-9, period)
    return np.unique(np.searchsorted(t, marks - 1e-9))


def _steps(ax, t: np.ndarray, values: np.ndarray, **kwargs):
    # Held over [t_k, t_k+1): repeat the last value so the final step is drawn.
    if len(values) == 0:
        return None
    return ax.step(t[: len(values) + 1], np.append(values, values[-1]), where="post", **kwargs)


def plot_snapshots(
    ax, trace: Mapping[str, np.ndarray], path: Path, robot: RobotParams, period: float = SNAPSHOT_PERIOD
) -> None:
    """Panel (a): the path, the robot's trajectory and snapshots every ``period`` s."""
    plot_path(ax, path)
    pose = trace["pose"]
    ax.plot(pose[:, 0], pose[:, 1], color="#4c72b0", linewidth=1.0, label="robot trajectory", zorder=2)
    idx = _snapshot_indices(trace["t"], period)
    frames = path.frame(trace["s"][idx])
    for n, k in enumerate(idx):
        x, y, theta = (float(v) for v in pose[k])
        draw_robot(
            ax,
            x,
            y,
            theta,
            robot,
            alpha=0.8,
            zorder=3 + 0.01 * n,
            label=f"robot (every {period:g} s)" if n == 0 else None,
        )
    ax.plot(
        np.atleast_1d(np.asarray(frames.x)),
        np.atleast_1d(np.asarray(frames.y)),
        "o",
        color=VIRTUAL_COLOR,
        markersize=3.5,
        label="virtual vehicle",
        zorder=6,
    )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"(a) snapshots every {period:g} s", fontsize=10)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4, frameon=False)
    ax.grid(True, linewidth=0.3)


def plot_wheels(ax, trace: Mapping[str, np.ndarray], q_max: float) -> None:
    """Panel (b): applied wheel speeds (commanded ones dotted where they differ) and +-q_max."""
    t, applied, commanded = trace["t"], trace["wheels_applied"], trace["wheels_commanded"]
    for i in range(3):
        _steps(ax, t, applied[:, i], color=WHEEL_COLORS[i], linewidth=1.0, label=f"$\\dot q_{i + 1}$ applied")
        if np.any(np.abs(commanded[:, i] - applied[:, i]) > 1e-12):
            _steps(
                ax,
                t,
                commanded[:, i],
                color=WHEEL_COLORS[i],
                linewidth=0.8,
                linestyle=":",
                label=f"$\\dot q_{i + 1}$ commanded",
            )
    for sign in (1.0, -1.0):
        ax.axhline(
            sign * q_max, color="red", linestyle="--", linewidth=1.0, label=r"$\pm\dot q_{max}$" if sign > 0 else None
        )
    ax.set_xlabel("time (s)")
    ax.set_ylabel("wheel speed (m/s)")
    ax.set_title("(b) wheel velocities", fontsize=10)
    ax.legend(fontsize=7, ncol=2, loc="best")
    ax.grid(True, linewidth=0.3)


def plot_velocities(ax, trace: Mapping[str, np.ndarray], u_ref: float | None = None) -> None:
    """Panel (c): applied body velocities u, v (m/s), omega (rad/s, right axis) and u_R."""
    t, body = trace["t"], trace["body_velocity"]
    lines: list[Any] = []
    lines += _steps(ax, t, body[:, 0], color="#1f77b4", linewidth=1.0, label="u") or []
    lines += _steps(ax, t, body[:, 1], color="#ff7f0e", linewidth=1.0, label="v") or []
    lines += _steps(ax, t, trace["action"], color="black", linewidth=1.2, label="$u_R$ (commanded)") or []
    if u_ref is not None:
        lines.append(ax.axhline(u_ref, color="grey", linestyle="--", linewidth=0.8, label="$u_{ref}$"))
    ax.set_xlabel("time (s)")
    ax.set_ylabel("u, v, $u_R$ (m/s)")
    right = ax.twinx()
    lines += _steps(right, t, body[:, 2], color="#2ca02c", linewidth=1.0, label=r"$\omega$") or []
    right.set_ylabel(r"$\omega$ (rad/s)")
    ax.set_title("(c) robot velocities", fontsize=10)
    ax.legend(lines, [ln.get_label() for ln in lines], fontsize=7, ncol=2, loc="best")
    ax.grid(True, linewidth=0.3)


def plot_errors(ax, trace: Mapping[str, np.ndarray]) -> None:
    """Panel (d): the state errors x_e, y_e (m) and theta_e (rad) of Eq. 7."""
    t, e = trace["t"], trace["errors"]
    ax.plot(t, e[:, 0], color="#1f77b4", linewidth=1.0, label="$x_e$ (m)")
    ax.plot(t, e[:, 1], color="#ff7f0e", linewidth=1.0, label="$y_e$ (m)")
    ax.plot(t, e[:, 2], color="#2ca02c", linewidth=1.0, label=r"$\theta_e$ (rad)")
    ax.axhline(0.0, color="black", linewidth=0.5)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("error (m, rad)")
    ax.set_title("(d) state errors in the path frame", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(True, linewidth=0.3)


def plot_episode(
    trace: Mapping[str, np.ndarray], path: Path, robot: RobotParams, title: str = "", u_ref: float | None = None
):
    """The paper's four-panel figure (Figs. 6-8) of one episode; returns the Figure."""
    fig = _figure(11.0, 8.0)
    axes = fig.subplots(2, 2)
    plot_snapshots(axes[0, 0], trace, path, robot)
    plot_wheels(axes[0, 1], trace, robot.q_max)
    plot_velocities(axes[1, 0], trace, u_ref)
    plot_errors(axes[1, 1], trace)
    if title:
        fig.suptitle(title)
    return fig


def plot_comparison(runs: Mapping[str, tuple[Mapping[str, np.ndarray], Path]], q_max: float, title: str = ""):
    """All agents in one figure: trajectories, position error, applied speed, peak wheel speed.

    ``runs`` maps an agent name to (trace, path) of its episode.
    """
    import matplotlib as mpl

    fig = _figure(12.0, 8.5)
    (ax_xy, ax_pos), (ax_speed, ax_wheel) = fig.subplots(2, 2)
    colors = mpl.colormaps["tab10"]
    drawn_paths: list[Path] = []
    for n, (name, (trace, path)) in enumerate(runs.items()):
        c = colors(n % 10)
        if not any(path is p for p in drawn_paths):
            plot_path(ax_xy, path, label="reference path" if not drawn_paths else None)
            drawn_paths.append(path)
        t, pose, e = trace["t"], trace["pose"], trace["errors"]
        ax_xy.plot(pose[:, 0], pose[:, 1], color=c, linewidth=1.0, label=name)
        ax_pos.plot(t, np.hypot(e[:, 0], e[:, 1]), color=c, linewidth=1.0, label=name)
        _steps(ax_speed, t, trace["speed"], color=c, linewidth=1.0, label=name)
        _steps(ax_wheel, t, np.max(np.abs(trace["wheels_applied"]), axis=1), color=c, linewidth=1.0, label=name)
    ax_wheel.axhline(q_max, color="red", linestyle="--", linewidth=1.0, label=r"$\dot q_{max}$")
    ax_xy.set(aspect="equal", xlabel="x (m)", ylabel="y (m)", title="(a) trajectories")
    ax_xy.set_adjustable("datalim")
    ax_pos.set(xlabel="time (s)", ylabel=r"$\sqrt{x_e^2 + y_e^2}$ (m)", title="(b) position error")
    ax_pos.set_yscale("symlog", linthresh=1e-3)
    ax_speed.set(xlabel="time (s)", ylabel="applied translational speed (m/s)", title="(c) robot speed")
    ax_wheel.set(xlabel="time (s)", ylabel=r"max$_i |\dot q_i|$ applied (m/s)", title="(d) peak wheel speed")
    for ax in (ax_xy, ax_pos, ax_speed, ax_wheel):
        ax.grid(True, linewidth=0.3)
        ax.legend(fontsize=7, ncol=2)
        ax.title.set_fontsize(10)
    if title:
        fig.suptitle(title)
    return fig


def figure_png(fig, dpi: int = 80, colors: int = 256) -> bytes:
    """``fig`` as palette PNG bytes.

    Line plots survive a ``colors``-entry adaptive palette unchanged to the eye, at about a
    third of the size of an RGBA PNG (the figures are committed to docs/).
    """
    from PIL import Image  # Pillow comes with matplotlib, which only the figures need

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    image = Image.open(buf).convert("RGB").quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    out = io.BytesIO()
    image.save(out, format="PNG", optimize=True)
    return out.getvalue()


def save_figure(fig, filename: str | os.PathLike, dpi: int = 80, colors: int = 256) -> None:
    """Save ``fig`` as a palette PNG (:func:`figure_png`), atomically.

    Through a uniquely named temporary file and os.replace, so there are no partial files
    and concurrent saves do not collide.
    """
    write_text_atomic(filename, figure_png(fig, dpi, colors))
