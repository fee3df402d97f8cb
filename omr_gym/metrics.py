"""The paper's performance indices (Table 1) and a recorder that collects them from an episode.

Definitions (docs/reproduction.md, "Metrics"): samples k = 0..K at the sampling time (K = 1200 for
60 s, the initial sample included).  Position error x_e^2 + y_e^2 (m^2), orientation error
theta_e^2 (rad^2), velocity error (v - u_ref)^2 with v the robot's *applied* translational
speed over each step (K samples).  MSE is the mean over samples, ISE the *sum* over samples
(Table 1's ISE / MSE ratio is about 1200 in every column).  Travel distance is
s(T) - s(0), the unwrapped arc length the virtual vehicle covered, in m.

Every index is computed on the TRUE state: :class:`EpisodeRecorder` reads ``info["truth"]``
(docs/robustness.md) when the info has it -- the true errors and pose, the wheel speeds the
driver applied at the true limit, the true body velocity and ``saturated`` against the true
wheel limit -- and the measured keys otherwise.  In the nominal preset the truth holds the
very values of the measured keys, so every figure is the same either way.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from omr_gym.info import TRUTH_KEY

__all__ = ["EpisodeMetrics", "EpisodeRecorder", "compute_metrics"]


@dataclass(frozen=True)
class EpisodeMetrics:
    """Table 1's indices of one episode (module docstring), and what else evaluation reports.

    Position errors in m^2, orientation in rad^2, velocity in (m/s)^2, travel in m; the
    last five fields are documented beside them.
    """

    mse_position: float
    ise_position: float
    mse_orientation: float
    ise_orientation: float
    mse_velocity: float
    ise_velocity: float
    travel_distance: float
    max_wheel_speed: float  # largest applied |q_i|, m/s
    max_wheel_speed_commanded: float  # largest commanded |q_i|, m/s
    saturated_steps: int  # steps whose commanded wheel speeds exceeded the (true) q_max
    limit_excess: float  # the commanded wheel speed's excess over the (true) limit integrated over time, m/s x s
    episode_cost: float  # sum of the stage costs (minus the return)
    steps: int

    def as_dict(self) -> dict[str, float | int]:
        """The fields as a dict (for JSON)."""
        return asdict(self)


def compute_metrics(
    tracking_errors: np.ndarray,
    speeds: np.ndarray,
    s: np.ndarray,
    u_ref: float,
    wheels_applied: np.ndarray | None = None,
    wheels_commanded: np.ndarray | None = None,
    saturated: np.ndarray | None = None,
    stage_costs: np.ndarray | None = None,
    constraint_costs: np.ndarray | None = None,
) -> EpisodeMetrics:
    """Table 1's indices from arrays.

    Args:
        tracking_errors: (K+1, 3) samples of (x_e, y_e, theta_e), the initial one included.
        speeds: (K,) applied translational speed over each step, m/s.
        s: (K+1,) unwrapped arc length of the virtual vehicle, m.
        u_ref: desired forward velocity, m/s.
        wheels_applied: (K, 3) applied wheel speeds per step, m/s.
        wheels_commanded: (K, 3) commanded wheel speeds per step, m/s.
        saturated: (K,) whether the commanded wheel speeds exceeded q_max.
        stage_costs: (K,) stage cost per step (minus the reward).
        constraint_costs: (K,) constraint cost per step (``info["cost"]``), m/s x s.
    """
    e = np.asarray(tracking_errors, dtype=float).reshape(-1, 3)
    v = np.asarray(speeds, dtype=float).ravel()
    s = np.asarray(s, dtype=float).ravel()
    if len(s) != len(e):
        raise ValueError(f"s has {len(s)} samples but tracking_errors has {len(e)}")
    pos = e[:, 0] ** 2 + e[:, 1] ** 2
    ori = e[:, 2] ** 2
    vel = (v - u_ref) ** 2
    empty = np.zeros((0, 3))

    def peak(q):
        q = empty if q is None else np.asarray(q, dtype=float)
        return float(np.max(np.abs(q))) if q.size else 0.0

    return EpisodeMetrics(
        mse_position=float(pos.mean()),
        ise_position=float(pos.sum()),
        mse_orientation=float(ori.mean()),
        ise_orientation=float(ori.sum()),
        mse_velocity=float(vel.mean()) if vel.size else 0.0,
        ise_velocity=float(vel.sum()),
        travel_distance=float(s[-1] - s[0]),
        max_wheel_speed=peak(wheels_applied),
        max_wheel_speed_commanded=peak(wheels_commanded),
        saturated_steps=int(np.sum(saturated)) if saturated is not None else 0,
        limit_excess=float(np.sum(constraint_costs)) if constraint_costs is not None else 0.0,
        episode_cost=float(np.sum(stage_costs)) if stage_costs is not None else 0.0,
        steps=len(v),
    )


def _truth(info: dict) -> Any:
    """``info["truth"]``, or ``info`` itself when it has none (the measured keys then)."""
    truth = info.get(TRUTH_KEY)
    return info if truth is None else truth


class EpisodeRecorder:
    """Collects an episode from the env's ``info`` dicts and returns its metrics and trace.

    Call :meth:`reset` with the reset ``info`` and :meth:`step` with each step's action,
    reward and ``info``.  The errors, pose, applied wheel speeds, body velocity, speed and
    ``saturated`` come from ``info["truth"]`` when present (the module docstring); the
    commanded wheel speeds, the action and ``s`` are the controller's own and exact.  The
    trace also keeps the measured errors and pose (``errors_measured``, ``pose_measured``).
    """

    def __init__(self, u_ref: float) -> None:
        self.u_ref = float(u_ref)
        self.reset_called = False

    def reset(self, info: dict) -> None:
        """Start a new episode from the reset ``info``."""
        self.reset_called = True
        truth = _truth(info)
        self.t = [0.0]
        self.errors = [np.asarray(truth["tracking_errors"], dtype=float)]
        self.s = [float(info["s"])]
        self.pose = [np.asarray(truth["pose"], dtype=float)]
        self.errors_measured = [np.asarray(info["tracking_errors"], dtype=float)]
        self.pose_measured = [np.asarray(info["pose"], dtype=float)]
        self.actions: list[float] = []
        self.speeds: list[float] = []
        self.rewards: list[float] = []
        self.saturated: list[bool] = []
        self.constraint: list[float] = []
        self.wheels_commanded: list[np.ndarray] = []
        self.wheels_applied: list[np.ndarray] = []
        self.body: list[np.ndarray] = []
        self.virtual_speed: list[float] = []

    def step(self, action: float, reward: float, info: dict, dt: float) -> None:
        """Record one step: the applied u_R (m/s), the reward, the step's ``info``, dt (s)."""
        if not self.reset_called:
            raise RuntimeError("EpisodeRecorder.step called before reset")
        truth = _truth(info)
        body = np.asarray(truth["body_velocity"], dtype=float)
        self.t.append(self.t[-1] + dt)
        self.errors.append(np.asarray(truth["tracking_errors"], dtype=float))
        self.s.append(float(info["s"]))
        self.pose.append(np.asarray(truth["pose"], dtype=float))
        self.errors_measured.append(np.asarray(info["tracking_errors"], dtype=float))
        self.pose_measured.append(np.asarray(info["pose"], dtype=float))
        self.actions.append(float(action))
        # |(u, v)| of the true body velocity: the env's info["speed"] is the same math.hypot
        # of the same floats in the nominal preset (and the controller's model otherwise).
        self.speeds.append(math.hypot(float(body[0]), float(body[1])))
        self.rewards.append(float(reward))
        self.saturated.append(bool(truth["saturated"]))
        self.constraint.append(float(info["cost"]))
        self.wheels_commanded.append(np.asarray(info["wheel_speeds_commanded"], dtype=float))
        self.wheels_applied.append(np.asarray(truth["wheel_speeds_applied"], dtype=float))
        self.body.append(body)
        self.virtual_speed.append(float(info["virtual_vehicle_speed"]))

    def metrics(self) -> EpisodeMetrics:
        """Table 1's indices of the episode recorded so far."""
        return compute_metrics(
            np.array(self.errors),
            np.array(self.speeds),
            np.array(self.s),
            self.u_ref,
            np.array(self.wheels_applied).reshape(-1, 3),
            np.array(self.wheels_commanded).reshape(-1, 3),
            np.array(self.saturated),
            -np.array(self.rewards),
            np.array(self.constraint),
        )

    def trace(self) -> dict[str, np.ndarray]:
        """Arrays for plotting: time, pose, errors, wheel speeds, body velocities, actions.

        ``pose``, ``errors``, ``wheels_applied`` and ``body_velocity`` are the true ones;
        ``pose_measured`` and ``errors_measured`` what the controller saw.
        """
        return {
            "t": np.array(self.t),
            "pose": np.array(self.pose),
            "errors": np.array(self.errors),
            "pose_measured": np.array(self.pose_measured),
            "errors_measured": np.array(self.errors_measured),
            "s": np.array(self.s),
            "action": np.array(self.actions),
            "speed": np.array(self.speeds),
            "wheels_commanded": np.array(self.wheels_commanded).reshape(-1, 3),
            "wheels_applied": np.array(self.wheels_applied).reshape(-1, 3),
            "body_velocity": np.array(self.body).reshape(-1, 3),
            "virtual_vehicle_speed": np.array(self.virtual_speed),
        }
