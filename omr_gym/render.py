"""Drawing the robot and its path: the env's renderer and helpers shared with the figures.

The robot is drawn once, in :func:`draw_robot`, in its body frame (x forward): a circular
body, a heading arrow and the three omni wheels at distance L_w from the centre.  Wheel i
rolls along n_i, the translational part of row i of Eq. 4 (n_1 = (cos d, sin d),
n_2 = (-cos d, sin d), n_3 = (0, -1)); rotation adds L_w omega to every wheel, so wheel i
sits where omega x p_i is parallel to n_i: p_i = L_w (n_i,y, -n_i,x).  For d = pi/6 that
puts the wheels at -60, +60 and 180 deg, 120 deg apart, with the heading between wheels
1 and 2.

:class:`Renderer` draws on a matplotlib Agg canvas that it creates once and reuses: the path
is drawn when it changes, the robot and the virtual vehicle only move (their transforms
are updated), so a frame costs one canvas draw.  It needs no display.  In ``human`` mode it
also shows the frames in a matplotlib window when an interactive backend is available, and
otherwise behaves like ``rgb_array`` (one warning, no crash).
"""

from __future__ import annotations

import os
import sys
import warnings
from typing import Any

import numpy as np

from omr_gym.paths import Path, PathFrame
from omr_gym.robot import RobotParams, wheel_jacobian

__all__ = ["Renderer", "RobotArtist", "draw_robot", "plot_path", "wheel_positions"]

FRAME_SIZE = (480, 480)  # pixels (height, width) of an rgb_array frame
DPI = 100
VIEW_MARGIN = 0.6  # m around the path's bounding box
BODY_COLOR = "#4c72b0"
WHEEL_COLOR = "#222222"
PATH_COLOR = "#888888"
VIRTUAL_COLOR = "#d62728"


def wheel_positions(robot: RobotParams) -> tuple[np.ndarray, np.ndarray]:
    """Wheel centres p_i (3, 2) in m and rolling directions n_i (3, 2), in the body frame."""
    n = wheel_jacobian(robot)[:, :2]
    p = robot.wheel_distance * np.stack([n[:, 1], -n[:, 0]], axis=1)
    return p, n


class RobotArtist:
    """The matplotlib artists of one drawn robot; :meth:`set_pose` moves them all.

    The artists are drawn in body coordinates (m) under a shared transform
    rotate(theta) + translate(x, y) + the axes' data transform.
    """

    def __init__(
        self,
        ax,
        robot: RobotParams,
        color: str = BODY_COLOR,
        alpha: float = 1.0,
        zorder: float = 3.0,
        label: str | None = None,
    ) -> None:
        from matplotlib.patches import Circle, FancyArrow, Polygon  # matplotlib: imported only when drawing

        self.ax = ax
        L = robot.wheel_distance
        body_radius = 0.85 * L
        wheel_len, wheel_w = 0.45 * L, 0.16 * L
        self.patches = [
            Circle(
                (0.0, 0.0),
                body_radius,
                facecolor=color,
                edgecolor="black",
                linewidth=0.8,
                alpha=0.35 * alpha + 0.15,
                zorder=zorder,
                label=label,
            ),
            FancyArrow(
                0.0,
                0.0,
                0.75 * body_radius,
                0.0,
                width=0.12 * L,
                head_width=0.35 * L,
                head_length=0.25 * L,
                length_includes_head=True,
                color="black",
                alpha=alpha,
                zorder=zorder + 0.2,
            ),
        ]
        p, n = wheel_positions(robot)
        for (px, py), (nx, ny) in zip(p, n, strict=True):
            along = np.array([nx, ny]) * wheel_len / 2.0
            across = np.array([-ny, nx]) * wheel_w / 2.0
            c = np.array([px, py])
            corners = [c + along + across, c - along + across, c - along - across, c + along - across]
            self.patches.append(
                Polygon(corners, closed=True, facecolor=WHEEL_COLOR, edgecolor="none", alpha=alpha, zorder=zorder + 0.1)
            )
        for patch in self.patches:
            ax.add_patch(patch)

    def set_pose(self, x: float, y: float, theta: float) -> None:
        """Place the robot at (x, y) in m with heading theta in rad."""
        from matplotlib.transforms import Affine2D  # matplotlib: imported only when drawing

        transform = Affine2D().rotate(float(theta)).translate(float(x), float(y)) + self.ax.transData
        for patch in self.patches:
            patch.set_transform(transform)

    def remove(self) -> None:
        """Remove the robot's artists from its axes."""
        for patch in self.patches:
            patch.remove()
        self.patches = []


def draw_robot(
    ax,
    x: float,
    y: float,
    theta: float,
    robot: RobotParams,
    color: str = BODY_COLOR,
    alpha: float = 1.0,
    zorder: float = 3.0,
    label: str | None = None,
) -> RobotArtist:
    """Draw the robot at pose (x, y, theta) (m, m, rad) on matplotlib axes ``ax``."""
    artist = RobotArtist(ax, robot, color=color, alpha=alpha, zorder=zorder, label=label)
    artist.set_pose(x, y, theta)
    return artist


def plot_path(ax, path: Path, n: int = 600, **kwargs):
    """Draw ``path`` as a dashed line on ``ax``; returns the Line2D."""
    pts = path.sample(n)
    if path.closed:
        pts = np.vstack([pts, pts[:1]])
    style = {"color": PATH_COLOR, "linestyle": "--", "linewidth": 1.2, "label": "reference path", "zorder": 1}
    style.update(kwargs)
    (line,) = ax.plot(pts[:, 0], pts[:, 1], **style)
    return line


def path_extent(path: Path, margin: float = VIEW_MARGIN) -> tuple[float, float, float, float]:
    """A square view (xmin, xmax, ymin, ymax) in m around the path, ``margin`` m wide."""
    pts = path.sample(400)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2.0, float(np.max(hi - lo)) / 2.0 + margin
    return centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half


def _display_available() -> bool:
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class Renderer:
    """Renders (x, y, theta, s) with the virtual vehicle's frame into uint8 RGB frames.

    Args:
        path: the reference path; may be reassigned between draws (the env does so on
            every render, since a reset may draw a new path).
        robot: the robot's geometry (wheel distance, wheel angle).
        human: also show the frames in a window, when a display and an interactive
            matplotlib backend exist.
    """

    def __init__(self, path: Path, robot: RobotParams, human: bool = False) -> None:
        from matplotlib.backends.backend_agg import FigureCanvasAgg  # matplotlib: imported only when drawing
        from matplotlib.figure import Figure  # matplotlib: imported only when drawing

        self.path = path
        self.robot = robot
        self.human = bool(human)
        height, width = FRAME_SIZE
        self._fig = Figure(figsize=(width / DPI, height / DPI), dpi=DPI)
        self._canvas = FigureCanvasAgg(self._fig)
        self._ax = self._fig.add_axes((0.09, 0.08, 0.88, 0.86))
        self._ax.set_aspect("equal")
        self._ax.set_xlabel("x (m)", fontsize=8)
        self._ax.set_ylabel("y (m)", fontsize=8)
        self._ax.tick_params(labelsize=7)
        self._ax.grid(True, linewidth=0.3)
        self._drawn_path: Path | None = None
        self._path_line = None
        self._trail_xy: list[tuple[float, float]] = []
        (self._trail,) = self._ax.plot([], [], color=BODY_COLOR, linewidth=1.0, zorder=2)
        self._robot = RobotArtist(self._ax, robot)
        (self._virtual,) = self._ax.plot([], [], "o", color=VIRTUAL_COLOR, markersize=5, zorder=5)
        self._text = self._ax.text(
            0.02, 0.98, "", transform=self._ax.transAxes, va="top", fontsize=8, family="monospace"
        )
        self._window: Any = None  # (pyplot, figure, image) in human mode; False: no display
        self._last_s: float | None = None

    def _sync_path(self) -> None:
        if self.path is self._drawn_path:
            return
        if self._path_line is not None:
            self._path_line.remove()
        self._path_line = plot_path(self._ax, self.path)
        xmin, xmax, ymin, ymax = path_extent(self.path)
        self._ax.set_xlim(xmin, xmax)
        self._ax.set_ylim(ymin, ymax)
        self._drawn_path = self.path
        self._trail_xy = []

    def new_episode(self) -> None:
        """Forget the trail of the previous episode (the env calls this on reset)."""
        self._trail_xy = []
        self._last_s = None

    def draw(self, state: tuple[float, float, float, float], frame: PathFrame) -> np.ndarray:
        """Frame (H, W, 3) uint8 of robot state (x, y, theta, s) and virtual vehicle ``frame``."""
        x, y, theta, s = (float(v) for v in state)
        self._sync_path()
        if self._last_s is not None and s < self._last_s - 1e-9:
            self._trail_xy = []  # a new episode (s never decreases within one)
        self._last_s = s
        self._trail_xy.append((x, y))
        trail = np.asarray(self._trail_xy)
        self._trail.set_data(trail[:, 0], trail[:, 1])
        self._robot.set_pose(x, y, theta)
        self._virtual.set_data([float(frame.x)], [float(frame.y)])
        self._text.set_text(f"s = {s:6.2f} m")
        self._canvas.draw()
        rgb = np.asarray(self._canvas.buffer_rgba())[..., :3].copy()
        if self.human:
            self._show(rgb)
        return rgb

    def _show(self, rgb: np.ndarray) -> None:
        if self._window is False:
            return
        if self._window is None:
            import matplotlib  # matplotlib: imported only when drawing

            interactive = matplotlib.get_backend().lower() not in ("agg", "pdf", "ps", "svg", "cairo", "template")
            if not (_display_available() and interactive):
                warnings.warn(
                    "render_mode='human' without a display or interactive matplotlib backend; "
                    "rendering off-screen like 'rgb_array'",
                    RuntimeWarning,
                    stacklevel=3,
                )
                self._window = False
                return
            import matplotlib.pyplot as plt  # matplotlib: imported only when drawing

            plt.ion()
            fig = plt.figure("OMRPathFollow-v0", figsize=(rgb.shape[1] / DPI, rgb.shape[0] / DPI), dpi=DPI)
            ax = fig.add_axes((0, 0, 1, 1))
            ax.axis("off")
            self._window = (plt, fig, ax.imshow(rgb))
        plt, fig, image = self._window
        image.set_data(rgb)
        fig.canvas.draw_idle()
        plt.pause(0.001)

    def close(self) -> None:
        """Close the window of human mode, if one was opened."""
        if self._window:
            plt, fig, _ = self._window
            plt.close(fig)
        self._window = None
        self._fig.clear()
