"""The nominal step written out by hand in one function, beside the env's compiled one.

    python benchmarks/flat_step.py [--steps 10000] [--repeats 7] [--check-steps 3000]

The env's step runs the paper's formulas from their one definition (``omr_gym.paths``,
``control_law``, ``dynamics``, ``cost``, ``robot``), written once for floats, NumPy arrays
and CasADi symbols, and compiled for its configuration (``omr_gym.kernel``).  This script
writes the nominal step of the paper preset (figure eight, constant theta_d, clip
saturation, Euler, the errors observation, u_R in m/s) out in one function, every float
operation in the order the definitions make it.  It first checks over ``--check-steps``
steps of random actions in [0, 0.45] m/s (the clip acting, resets by the time limit and at
the end) that it returns what the env returns, bit for bit: observation, reward, flags and
every info value.  Then it times Pendulum-v1, the env and the flat step through the same
wrappers as ``gym.make``, interleaved, and prints medians and each one's ratio to Pendulum-v1 (the
median of the per-repeat ratios).

This is a measurement, not a second simulator: nothing imports it, and it refuses to time
a step that differs from the env's.  It bounds what is left to gain for the single step
(docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import functools
import math
import platform
from typing import Any

import gymnasium as gym
import numpy as np

import omr_gym  # noqa: F401  (registers the env)
from harness.cli import Parser, positive_int
from harness.timing import interleaved, medians, steps_per_second
from omr_gym.closed_loop import STANDSTILL_FRACTION, STANDSTILL_STEPS, warn_standstill
from omr_gym.cost import SATURATION_TOLERANCE
from omr_gym.env import OMRPathFollowEnv
from omr_gym.paths import ConstantOrientation, FigureEight

_F64, _F32 = np.dtype(float), np.dtype(np.float32)
_PI, _TWO_PI = np.pi, 2.0 * np.pi


class FlatStep(OMRPathFollowEnv):
    """``OMRPathFollow-v0``'s paper preset with its step written out in one function (reset is the env's)."""

    def __init__(self) -> None:
        super().__init__()
        cfg, path = self.config, self.path
        if not (isinstance(path, FigureEight) and isinstance(path.orientation, ConstantOrientation)):
            raise TypeError("the flat step is written for the figure eight with a constant theta_d")
        fourier = path._map
        fourier._build_lists()
        c, sd, wheel_distance = cfg.robot._wheel_terms
        self._k = (
            (cfg.Q[0], cfg.Q[1], cfg.Q[2], cfg.R, cfg.u_ref, cfg.robot.q_max, cfg.dt),
            (cfg.gains.k1, cfg.gains.k2, -cfg.gains.k3, cfg.gains.eps, c, sd, wheel_distance, -c),
            (path.length, fourier._h, fourier._size, fourier._value_list, fourier._slope_list),
            (path.a, path.b, -path.a, 2.0 * path.b, -4.0 * path.b, path.orientation.value),
            (cfg.max_distance, self._u_max, STANDSTILL_FRACTION * cfg.u_ref, *self._obs_low, *self._obs_high),
        )

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        out = super().reset(**kwargs)
        ev, law = self._ev, self._ev.law  # type: ignore[union-attr]
        self._now = (*self._state, ev.x_e, ev.y_e, ev.theta_e, law.k_s, law.q1, law.q2, law.q3, law.peak)  # type: ignore[misc]
        return out

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        (Q0, Q1, Q2, R, u_ref, q_max, dt), gains, table, eight, bounds = self._k
        k1, k2, minus_k3, eps, c, sd, L, minus_c = gains
        max_distance, u_max, still_speed, lo_x, lo_y, lo_t, hi_x, hi_y, hi_t = bounds
        if not (isinstance(action, np.ndarray) and action.shape == (1,) and action.dtype.kind == "f"):
            raise ValueError("the flat step takes a float array of shape (1,)")
        value = float(action.item())
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        value = 0.0 if 0.0 > value else value
        u_R = u_max if u_max < value else value
        self._standstill = self._standstill + 1 if u_R <= still_speed else 0
        if self._standstill == STANDSTILL_STEPS:
            warn_standstill()
        x, y, theta, s, x_e, y_e, theta_e, k_s, g1, g2, g3, peak = self._now
        # the stage cost at the sampling instant
        tracking = Q0 * x_e**2 + Q1 * y_e**2 + Q2 * theta_e**2
        speed_cost = R * (u_R - u_ref) ** 2
        peak_speed = peak * u_R
        saturated = peak_speed > q_max * (1.0 + SATURATION_TOLERANCE)
        constraint = dt * (peak_speed - q_max) if saturated else 0.0
        # the wheels, Eq. 6 and the Euler step
        c1, c2, c3 = g1 * u_R, g2 * u_R, g3 * u_R
        if peak_speed <= 1.0 * q_max:
            a1, a2, a3 = c1, c2, c3
        else:
            out = self._saturation(np.array((c1, c2, c3), dtype=float))  # type: ignore[misc]
            a1, a2, a3 = out[0], out[1], out[2]
        bu = (a1 - a2) / (2.0 * c)
        bv = (a1 + a2 - 2.0 * a3) / (2.0 * (1.0 + sd))
        bw = (a3 + bv) / L
        ct, st = math.cos(theta), math.sin(theta)
        nx, ny, nth = float(x + dt * (ct * bu - st * bv)), float(y + dt * (st * bu + ct * bv)), float(theta + dt * bw)
        ns = float(s + dt * k_s * u_R)
        # the law at the new state: the frame (t(s), the curve), the errors (Eq. 7) and Eq. 9
        length, h, size, values, slopes = table
        sw = ns - length * math.floor(ns / length)
        u = sw / h
        i = int(u)
        if i >= size:
            i = size - 1
        tau = u - i
        tau2 = tau * tau
        tau3 = tau2 * tau
        cubic, square = 2.0 * tau3, 3.0 * tau2
        t = (
            values[i] * (cubic - square + 1.0)
            + slopes[i] * (tau3 - 2.0 * tau2 + tau)
            + values[i + 1] * (square - cubic)
            + slopes[i + 1] * (tau3 - tau2)
        )
        a, b, minus_a, two_b, minus_four_b, theta_value = eight
        t2 = 2.0 * t
        sin_t, cos_t, sin_2t, cos_2t = math.sin(t), math.cos(t), math.sin(t2), math.cos(t2)
        dx, dy, ddx, ddy = a * cos_t, two_b * cos_2t, minus_a * sin_t, minus_four_b * sin_2t
        phi = math.atan2(dy, dx)
        speed_sq = dx * dx + dy * dy
        kappa = (dx * ddy - dy * ddx) / (speed_sq * math.sqrt(speed_sq))  # the frame's (the env computes it too)
        zero = 0.0 * sw
        theta_d, dtheta_d = zero + theta_value, zero
        ex, ey = nx - a * sin_t, ny - b * sin_2t
        cp, sp = math.cos(phi), math.sin(phi)
        nx_e, ny_e = cp * ex + sp * ey, cp * ey - sp * ex
        angle = nth - theta_d
        nth_e = angle - _TWO_PI * math.ceil((angle - _PI) / _TWO_PI)
        sigma = math.asin(k2 * ny_e / (abs(ny_e) + eps))
        nk_s = k1 * nx_e + math.cos(sigma)
        omega = minus_k3 * nth_e + dtheta_d * nk_s
        heading = phi - sigma - nth
        hu, hv = math.cos(heading), math.sin(heading)
        sv, rot = sd * hv, L * omega
        n1, n2, n3 = c * hu + sv + rot, minus_c * hu + sv + rot, rot - hv
        npeak = max(abs(n1), abs(n2), abs(n3))
        self._now = (nx, ny, nth, ns, nx_e, ny_e, nth_e, nk_s, n1, n2, n3, npeak)
        self._frame = (phi, kappa, theta_d, dtheta_d, hu, hv, omega)  # kept, as the env keeps its evaluation
        off_path = not (math.sqrt(nx_e * nx_e + ny_e * ny_e) <= max_distance)
        u_feasible = q_max / npeak
        # the info and the observation
        arr = np.array((nx, ny, nth, nx_e, ny_e, nth_e, c1, c2, c3, a1, a2, a3, bu, bv, bw, 1.0, 1.0, 1.0), _F64)
        pose, errors, commanded, applied, body, traction = arr[:3], arr[3:6], arr[6:9], arr[9:12], arr[12:15], arr[15:]
        truth = {
            "pose": pose,
            "tracking_errors": errors,
            "q_max": self._q_max,
            "wheel_distance": self._wheel_distance,
            "traction": traction,
            "wheel_speeds_applied": applied,
            "wheel_speeds_motor": applied,
            "wheel_speeds_effective": applied,
            "body_velocity": body,
            "saturated": saturated,
        }
        info = {
            "s": ns,
            "pose": pose,
            "tracking_errors": errors,
            "max_feasible_speed": u_feasible,
            "truth": truth,
            "wheel_speeds_commanded": commanded,
            "wheel_speeds_applied": applied,
            "body_velocity": body,
            "saturated": saturated,
            "speed": math.hypot(bu, bv),
            "virtual_vehicle_speed": k_s * u_R,
            "action": u_R,
            "cost_tracking": tracking,
            "cost_speed": speed_cost,
            "cost_wheel": 0.0,
            "cost": constraint,
            "off_path": off_path,
            "path_end": False,
        }
        ox = lo_x if lo_x > nx_e else nx_e
        oy = lo_y if lo_y > ny_e else ny_e
        ot = lo_t if lo_t > nth_e else nth_e
        obs = np.array((hi_x if hi_x < ox else ox, hi_y if hi_y < oy else oy, hi_t if hi_t < ot else ot), _F32)
        return obs, -(tracking + speed_cost + 0.0), off_path, False, info


def wrapped(env: gym.Env) -> gym.Env:
    """The wrappers ``gym.make`` puts around the env (time limit, order check, passive checker)."""
    return gym.wrappers.TimeLimit(gym.wrappers.OrderEnforcing(gym.wrappers.PassiveEnvChecker(env)), 1200)


def same(a: Any, b: Any) -> bool:
    """Equal to the bit, of the same types, and dicts in the same key order."""
    if isinstance(a, dict):
        return isinstance(b, dict) and list(a) == list(b) and all(same(a[k], b[k]) for k in a)
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return type(a) is type(b) and (a == b or a is b)


def check(steps: int) -> None:
    """Refuse to time a flat step that returns anything the env's does not."""
    actions = np.random.default_rng(0).uniform(0.0, 0.45, size=(steps, 1)).astype(np.float32)
    env, flat = gym.make("OMRPathFollow-v0"), wrapped(FlatStep())
    env.reset(seed=0)
    flat.reset(seed=0)
    for n, a in enumerate(actions):
        expected, got = env.step(a), flat.step(a)
        if not all(same(e, g) for e, g in zip(expected, got, strict=True)):
            raise SystemExit(f"flat_step.py: the flat step differs from the env's step at step {n}: not timed")
        if expected[2] or expected[3]:
            env.reset(seed=n)
            flat.reset(seed=n)


def main() -> None:
    parser = Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=positive_int, default=10000, help="steps per env and repeat (default: 10000)")
    parser.add_argument("--repeats", type=positive_int, default=7, help="interleaved repeats (default: 7)")
    parser.add_argument("--check-steps", type=positive_int, default=3000, help="steps compared first (default: 3000)")
    args = parser.parse_args()
    check(args.check_steps)
    action = np.array([0.2], np.float32)
    cases = {
        "Pendulum-v1": (gym.make("Pendulum-v1"), np.array([0.5], np.float32)),
        "OMRPathFollow-v0 (paper preset)": (gym.make("OMRPathFollow-v0"), action),
        "the same step written out flat": (wrapped(FlatStep()), action),
    }
    measures = {name: functools.partial(steps_per_second, env, a, args.steps) for name, (env, a) in cases.items()}
    rates = interleaved(measures, args.repeats)
    print(f"machine: {platform.processor() or platform.machine()}, python {platform.python_version()}")
    print(f"checked: {args.check_steps} steps equal to the env's, bit for bit")
    print(f"{'env':36s} {'steps/s (median)':>18s} {'ratio to Pendulum-v1':>22s}")
    for name, (rate, ratio) in medians(rates, "Pendulum-v1").items():
        print(f"{name:36s} {rate:18,.0f} {ratio:22.2f}")


if __name__ == "__main__":
    main()
