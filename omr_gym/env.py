"""``OMRPathFollow-v0``: path following of a three-wheeled omnidirectional robot."""

from __future__ import annotations

import math
from collections import deque
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from omr_gym.backend import MATH
from omr_gym.closed_loop import (
    STANDSTILL_STEPS,
    draw_path,
    episode_end,
    make_env_path,
    path_choices,
    warn_standstill,
)
from omr_gym.config import ActionScale, EnvConfig, Observation, make_config
from omr_gym.control_law import max_feasible_speed, tracking_errors
from omr_gym.cost import SATURATION_TOLERANCE, stage_cost
from omr_gym.dynamics import Advance, LawEvaluation, advance, evaluate_law
from omr_gym.info import TRUTH_KEY, state_info, step_info, truth_info
from omr_gym.observation import action_space, observation_space, observe, speed_from_action
from omr_gym.paths import Path
from omr_gym.perturbation import (
    NOISE_BLOCK,
    EpisodeDraw,
    Wheels,
    draw_episode,
    lag_factors,
    measure,
    model_wheels,
    over_limit,
    plant_advance,
)
from omr_gym.saturation import Saturation, saturate
from omr_gym.scenarios import check_arc_length, check_reset_options, initial_state

__all__ = ["EnvConfig", "OMRPathFollowEnv"]


class OMRPathFollowEnv(gym.Env):
    """Path following of a three-wheeled omnidirectional robot; the agent chooses u_R.

    ## Description

    A three-wheeled omnidirectional mobile robot follows a reference path with the
    path-following law of Oftadeh et al. as used in "Path Following and Velocity Optimizing
    for an Omnidirectional Mobile Robot" (Eq. 9).  The law steers; the agent chooses only
    the forward velocity u_R.  Each wheel speed the law commands is u_R times a function of
    the state, and every wheel is limited to |q_i| <= q_max = 0.3 m/s: too fast a u_R in a
    tight turn saturates the wheels, the robot leaves the path, and the cost rises.

    ## Action Space

    ``Box(0, u_max, (1,), float32)``: the forward velocity u_R in m/s (``u_max`` = 0.4 m/s by
    default, the paper's Section 2 bound).  With ``action_scale="unit"``: ``Box(-1, 1)``,
    mapped affinely onto [0, u_max] (a fresh Gaussian policy then drives at u_ref instead of
    standing still; docs/environment.md, "Action").  Values outside the box are clipped to
    it; a NaN, an infinity, a boolean or a wrong shape raises ``ValueError`` and leaves the
    state unchanged.  ``info["action"]`` is the applied u_R in m/s.

    ## Observation Space

    ``"errors"`` (default), float32, the path-frame error of Eq. 7:

    | index | name    | min   | max  | unit |
    |-------|---------|-------|------|------|
    | 0     | x_e     | -2 d  | 2 d  | m    |
    | 1     | y_e     | -2 d  | 2 d  | m    |
    | 2     | theta_e | -pi   | pi   | rad  |

    with d = ``max_distance`` (1.5 m).  ``observation="extended"`` appends, for agents that
    must generalise across paths: cos and sin of phi_d - theta (the path direction in the
    body frame, which decides how the wheels share the load), kappa at s, s + 0.25 m and
    s + 0.5 m (1/m, clipped to +-20), d theta_d / ds (rad/m, clipped to +-20) and the
    largest feasible u_R at the current state divided by u_ref (clipped to [0, 5]).

    ## Rewards

    Minus the paper's stage cost at the sampling instant:
    ``r = -(x_e, y_e, theta_e) Q (x_e, y_e, theta_e)^T - R (u_R - u_ref)^2 - w sum_i max(0, |q_i| - q_max)^2``
    with Q = diag(0.1, 1, 0.1), R = 0.01 and ``wheel_penalty`` w = 0 by default; ``info``
    carries ``cost_tracking``, ``cost_speed`` and ``cost_wheel``, whose sum is -r.

    ## Starting State

    ``reset(options={"scenario": "paper"})``: the paper's start (Section 5), reconciled with
    Table 1 (``omr_gym.scenarios``); ``"paper-literal"`` reads the text literally.  Without a
    scenario: s0 uniform on the path (the first 30 % of an open path) and the error drawn
    uniformly from |x_e| <= 0.4 m, |y_e| <= 0.7 m, |theta_e| <= pi/2.  ``options`` may also
    give ``"pose"`` (x, y, theta) and ``"s"``.  On ``path="random"`` every reset draws a new
    curve from the env's generator.

    ## Episode End

    Terminated when the robot is farther than ``max_distance`` (1.5 m) from its virtual
    vehicle, or when the virtual vehicle reaches the end of an open path.  Truncated by the
    time limit (``max_episode_steps`` = 1200, 60 s at Delta = 0.05 s).

    ## Arguments

    ```python
    import gymnasium as gym
    import omr_gym  # registers the env
    env = gym.make("OMRPathFollow-v0", path="eight", saturation="clip")
    ```

    ``path``: ``"eight"``, ``"circle"``, ``"line"``, ``"random"``, a ``Path``, an N x 2
    waypoint array, or a list of closed path names (``["eight", "circle", "random"]``: one
    drawn per reset from the reset's generator); ``theta_d``: a number (constant, default 3 pi / 2), ``"tangent"`` or an
    ``Orientation``; ``saturation``: ``"clip"`` (default), ``"none"``, ``"scale"``,
    ``"priority"`` with ``priority_share`` in [0, 1]; ``robot``: ``RobotParams`` or a dict of
    its fields; ``q_max``; ``gains``: ``ControlGains`` or a dict; ``u_ref``; ``u_max``;
    ``dt``; ``integrator``: ``"euler"`` (paper) or ``"exact"``; ``Q``; ``R``;
    ``wheel_penalty``; ``max_distance``; ``observation``: ``"errors"``, ``"extended"`` or
    ``"extended+history"`` (the extended values and the commands in flight under a delay);
    ``perturbation``: ``"nominal"`` (default), ``"mild"``, ``"realistic"``, ``"harsh"``, a
    ``Perturbation`` or a dict, with ``perturbation_scale`` (docs/robustness.md);
    ``render_mode``: ``"rgb_array"`` or ``"human"``; ``action_scale``: ``"physical"``
    (u_R in m/s) or ``"unit"`` ([-1, 1] onto [0, u_max], what Gaussian policies learn
    from); ``perturbation`` and ``perturbation_scale``: a real robot's imperfections
    (docs/robustness.md).  Every argument but ``path``, ``theta_d`` and ``render_mode`` is a
    field of :class:`omr_gym.config.EnvConfig` (defaults: the paper's values), validated
    there; ``env.unwrapped.config`` holds the result.

    ``info``: the keys of :data:`omr_gym.info.INFO_KEYS`, with units and meaning.

    ## Version History

    * v0: initial release.
    """

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(self, path: Any = "eight", theta_d: Any = None, render_mode: str | None = None, **config: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; valid choices: {self.metadata['render_modes']}")
        self.config: EnvConfig = make_config(**config)
        # Videos play in real time: one frame per sampling period.
        self.metadata = {**type(self).metadata, "render_fps": _frames_per_second(self.config.dt)}
        self._theta_d = theta_d
        self._random_path = isinstance(path, str) and path == "random"
        self._choices = path_choices(path, theta_d)  # None unless path lists names to draw from
        self.path: Path = (
            make_env_path(path, theta_d, 0)
            if self._choices is None
            else draw_path(self._choices, theta_d, np.random.default_rng(0))
        )
        self.render_mode = render_mode
        self._renderer: Any = None

        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self._obs_low = self.observation_space.low.tolist()
        self._obs_high = self.observation_space.high.tolist()
        self._state: tuple[float, float, float, float] | None = None  # (x, y, theta, s) in float64
        self._ev: LawEvaluation | None = None
        self._u_feasible = math.inf
        self._unit_actions = self.config.action_scale is ActionScale.UNIT
        self._u_max = self.config.u_max
        self._standstill = 0  # consecutive steps with u_R = 0 (physical actions)
        # The perturbed plant (docs/robustness.md); None in the nominal preset.
        plant = self.config.plant
        self._plant = None if plant.nominal else plant
        self._lag = lag_factors(plant, self.config.dt)
        self._in_flight: deque[float] = deque()  # the commands chosen but not yet acting, m/s
        self._draw = EpisodeDraw((1.0, 1.0, 1.0), 1.0, self.config.robot.wheel_distance)
        self._motor: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._noise: list[list[float]] = []  # the block of pose noise (floats: the fast path)
        self._noise_at = 0
        self._true_ev: LawEvaluation | None = None  # the true errors with the law at the measured state
        self._measured: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the measured pose
        self._truth: dict[str, Any] = {}

    # ------------------------------------------------------------------ helpers
    def _evaluate(self, state: tuple[float, float, float, float]) -> LawEvaluation:
        robot = self.config.robot
        x, y, theta, s = self._state = state
        self._ev = ev = evaluate_law(x, y, theta, s, self.path, robot, self.config.gains, MATH)
        self._u_feasible = max_feasible_speed(ev.law, robot.q_max, MATH)
        return ev

    def _observation(self, ev: LawEvaluation, theta: float, s: float) -> np.ndarray:
        return observe(self.config, self.path, ev, theta, s, self._u_feasible, self._obs_low, self._obs_high, MATH)

    def _measured_observation(self, ev: LawEvaluation, s: float) -> np.ndarray:
        """The observation at the measured pose, with the commands in flight if asked for."""
        cfg, theta = self.config, self._measured[2]
        history = self._in_flight if cfg.observation is Observation.EXTENDED_HISTORY else None
        return observe(cfg, self.path, ev, theta, s, self._u_feasible, self._obs_low, self._obs_high, MATH, history)

    # ------------------------------------------------------------------ API
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode (the class docstring's "Starting State"); returns (obs, info)."""
        options = check_reset_options(options)  # first: a bad option changes nothing
        check_arc_length(options, self.path)  # (a random path is closed: any s is on it)
        super().reset(seed=seed)
        if self._choices is not None:
            self.path = draw_path(self._choices, self._theta_d, self.np_random)
        elif self._random_path:
            self.path = make_env_path("random", self._theta_d, self.np_random)
        x, y, theta, s = state = initial_state(self.path, self.np_random, options)
        if self._renderer is not None:
            self._renderer.new_episode()
        if self._plant is not None:
            return self._reset_plant(state), self._perturbed_info(at_reset=True)
        ev = self._evaluate(state)
        info = state_info(x, y, theta, s, ev, self._u_feasible, MATH)
        info[TRUTH_KEY] = self._nominal_truth(info, np.zeros(3), np.zeros(3), False)  # nothing has moved yet
        info["path"] = self.path
        if self.render_mode == "human":
            self.render()
        return self._observation(ev, theta, s), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply u_R = ``action`` (m/s) for one sampling period; returns Gymnasium's 5-tuple."""
        if self._state is None or self._ev is None:
            raise RuntimeError("call reset() before step()")
        u_R = self._check_action(action)
        if self._plant is not None:
            return self._perturbed_step(u_R)
        cfg, ev = self.config, self._ev
        robot = cfg.robot
        x, y, theta, s = self._state
        cost = stage_cost(cfg, ev, u_R, MATH)
        # Every strategy leaves feasible wheel speeds unchanged (tested), so the saturation
        # function is only called when a wheel is over the limit (exactly: ``saturated``
        # allows 1e-9 of round-off for counting, the applied speeds allow none).
        law = ev.law
        over = max(abs(law.q1), abs(law.q2), abs(law.q3)) * u_R > robot.q_max
        moved = advance(x, y, theta, s, u_R, law, robot, cfg.dt, cfg.integrator, self._saturate if over else None, MATH)
        nx, ny, nth, ns = float(moved[0]), float(moved[1]), float(moved[2]), float(moved[3])
        new = self._evaluate((nx, ny, nth, ns))
        off_path, path_end = episode_end(cfg, self.path, new, ns, MATH)
        info = state_info(nx, ny, nth, ns, new, self._u_feasible, MATH)
        info[TRUTH_KEY] = None  # its place in the key order; the dict is built from the step's arrays
        step_info(u_R, ev, moved, cost, MATH, into=info)
        info[TRUTH_KEY] = self._nominal_truth(info, info["wheel_speeds_applied"], info["body_velocity"], cost.saturated)
        info["off_path"] = off_path
        info["path_end"] = path_end
        if self.render_mode == "human":
            self.render()
        obs = observe(cfg, self.path, new, nth, ns, self._u_feasible, self._obs_low, self._obs_high, MATH)
        return obs, float(-(cost.tracking + cost.speed + cost.wheel)), bool(off_path or path_end), False, info

    def _saturate(self, q: np.ndarray) -> np.ndarray:
        cfg = self.config
        return saturate(q, cfg.saturation, cfg.robot, cfg.priority_share)

    def _nominal_truth(
        self, info: dict[str, Any], applied: np.ndarray, body: np.ndarray, saturated: Any
    ) -> dict[str, Any]:
        """``info["truth"]`` of the nominal preset: the measured keys are the true ones.

        A dict literal of the objects already in ``info`` and the step's applied wheel
        speeds, body velocity and ``saturated`` (this runs at every nominal step).
        """
        robot = self.config.robot
        return {
            "pose": info["pose"],
            "tracking_errors": info["tracking_errors"],
            "q_max": robot.q_max,
            "wheel_distance": robot.wheel_distance,
            "traction": _FULL_TRACTION.copy(),  # a new object per call (Gymnasium checks it)
            "wheel_speeds_applied": applied,
            "wheel_speeds_motor": applied,
            "wheel_speeds_effective": applied,
            "body_velocity": body,
            "saturated": saturated,
        }

    # ------------------------------------------------------------------ the perturbed plant
    def _reset_plant(self, state: tuple[float, float, float, float]) -> np.ndarray:
        """Draw the episode's plant (after the start state), put the robot at rest, measure."""
        assert self._plant is not None
        rng = self.np_random
        self._draw = draw_episode(self._plant, self.config.robot, rng)
        self._noise = rng.standard_normal((NOISE_BLOCK, 3)).tolist()
        self._noise_at = 0
        self._in_flight = deque([0.0] * self._plant.delay_steps)
        self._motor = (0.0, 0.0, 0.0)
        self._truth = _at_rest()
        self._truth.update(wheel_speeds_motor=np.zeros(3), wheel_speeds_effective=np.zeros(3))
        ev = self._evaluate_measured(state)
        return self._measured_observation(ev, state[3])

    def _evaluate_measured(self, state: tuple[float, float, float, float]) -> LawEvaluation:
        """The law at the measured pose (the robot's view) and the true errors (the truth's)."""
        assert self._plant is not None
        cfg = self.config
        x, y, theta, s = self._state = state
        mx, my, mth = self._measured = measure(x, y, theta, self._noise[self._noise_at], self._plant)
        self._noise_at += 1
        if self._noise_at == NOISE_BLOCK:
            self._noise, self._noise_at = self.np_random.standard_normal((NOISE_BLOCK, 3)).tolist(), 0
        self._ev = ev = evaluate_law(mx, my, mth, s, self.path, cfg.robot, cfg.gains, MATH)
        x_e, y_e, theta_e = tracking_errors(x, y, theta, ev.frame, MATH)
        self._true_ev = ev._replace(x_e=x_e, y_e=y_e, theta_e=theta_e)
        self._u_feasible = max_feasible_speed(ev.law, cfg.robot.q_max, MATH)
        return ev

    def _perturbed_step(self, u_R: float) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """One step of the perturbed plant (docs/robustness.md, "One perturbed step")."""
        assert self._ev is not None and self._true_ev is not None and self._state is not None
        cfg, ev, draw = self.config, self._ev, self._draw
        if self._in_flight:
            self._in_flight.append(u_R)
            u_act = self._in_flight.popleft()
        else:
            u_act = u_R
        cost = stage_cost(cfg, self._true_ev, u_act, MATH)  # the true errors: what really happens
        sat = None if cfg.saturation is Saturation.NONE else self._saturate
        wheels = Wheels(self._motor, self._lag, draw.limit_ratio, draw.traction, draw.wheel_distance)
        moved = plant_advance(*self._state, u_act, ev.law, cfg.robot, cfg.dt, cfg.integrator, wheels, sat, MATH)
        m1, m2, m3 = moved.motor
        self._motor = (float(m1), float(m2), float(m3))
        applied, body = model_wheels(moved.commanded, cfg.robot, sat, MATH)
        believed = Advance(moved.x, moved.y, moved.theta, moved.s, moved.commanded, applied, body)
        step = step_info(u_act, ev, believed, cost, MATH)
        step["action"] = u_R
        q_true = draw.limit_ratio * cfg.robot.q_max
        self._truth = {
            "wheel_speeds_applied": np.array(moved.applied, dtype=float),
            "wheel_speeds_motor": np.array(moved.motor, dtype=float),
            "wheel_speeds_effective": np.array(moved.effective, dtype=float),
            "body_velocity": np.array(moved.body, dtype=float),
            "saturated": bool(over_limit(moved.commanded, q_true, SATURATION_TOLERANCE, MATH)),
        }
        state = (float(moved.x), float(moved.y), float(moved.theta), float(moved.s))
        new = self._evaluate_measured(state)
        assert self._true_ev is not None
        end = episode_end(cfg, self.path, self._true_ev, state[3], MATH)
        info = self._perturbed_info(at_reset=False)
        info.update(step)
        info.update(end._asdict())
        if self.render_mode == "human":
            self.render()
        obs = self._measured_observation(new, state[3])
        return obs, -float(cost.total), bool(end.off_path or end.path_end), False, info

    def _perturbed_info(self, at_reset: bool) -> dict[str, Any]:
        """The state keys at the measured pose, and the truth."""
        assert self._ev is not None and self._true_ev is not None and self._state is not None
        x, y, theta, s = self._state
        mx, my, mth = self._measured
        info = state_info(mx, my, mth, s, self._ev, self._u_feasible, MATH)
        draw, tev = self._draw, self._true_ev
        info[TRUTH_KEY] = truth_info(
            MATH,
            pose=np.array((x, y, theta)),
            tracking_errors=np.array((tev.x_e, tev.y_e, tev.theta_e)),
            q_max=draw.limit_ratio * self.config.robot.q_max,
            wheel_distance=draw.wheel_distance,
            traction=np.array(draw.traction),
            **{k: v.copy() if isinstance(v, np.ndarray) else v for k, v in self._truth.items()},
        )
        if at_reset:
            info["path"] = self.path
            if self.render_mode == "human":
                self.render()
        return info

    def _check_action(self, action: Any) -> float:
        if isinstance(action, np.ndarray) and action.shape == (1,) and action.dtype.kind == "f":
            value = float(action[0])
        else:
            value = _scalar_action(action)
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        # Clipped to the action space: min(max(value, low), high), written out.
        if self._unit_actions:
            value = -1.0 if -1.0 > value else value
            return float(speed_from_action(self.config, 1.0 if 1.0 < value else value))
        u_max = self._u_max
        value = 0.0 if 0.0 > value else value
        u_R = u_max if u_max < value else value
        self._standstill = self._standstill + 1 if u_R == 0.0 else 0
        if self._standstill == STANDSTILL_STEPS:
            warn_standstill()
        return u_R

    @property
    def state(self) -> tuple[float, float, float, float] | None:
        """(x, y, theta, s): the robot pose in m, m, rad and the virtual vehicle's arc length."""
        return self._state

    def render(self) -> np.ndarray | None:
        """The current frame (``"rgb_array"``: an RGB array; ``"human"``: drawn in a window)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        if self._state is None or self._ev is None:
            raise RuntimeError("call reset() before render(): there is no state to draw yet")
        from omr_gym.render import Renderer  # matplotlib: imported only when rendering

        if self._renderer is None:
            self._renderer = Renderer(self.path, self.config.robot, human=self.render_mode == "human")
        self._renderer.path = self.path
        frame = self._renderer.draw(self._state, self._ev.frame)
        return frame if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        """Close the render window, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


#: The nominal traction factors (copied into each info: infos share no mutable object).
_FULL_TRACTION = np.ones(3)


def _at_rest() -> dict[str, Any]:
    """The truth's per-step fields at reset (nothing has moved yet), as new objects."""
    return {"wheel_speeds_applied": np.zeros(3), "body_velocity": np.zeros(3), "saturated": False}


def _scalar_action(action: Any) -> float:
    """A single forward velocity from a scalar or a one-element array; booleans refused."""
    try:
        a = np.asarray(action)
    except (TypeError, ValueError):
        raise ValueError(f"action must be a number (u_R in m/s), got {action!r}") from None
    if a.dtype == np.bool_ or not (np.issubdtype(a.dtype, np.number) and a.dtype.kind != "c"):
        raise ValueError(f"action must be a real number (u_R in m/s), got {action!r}")
    if a.shape not in ((), (1,)):
        raise ValueError(f"action must be a single forward velocity u_R (shape (1,) or scalar), got shape {a.shape}")
    return float(a.reshape(()))


def _frames_per_second(dt: float) -> int | float:
    fps = 1.0 / dt
    return round(fps) if abs(fps - round(fps)) < 1e-9 else fps
