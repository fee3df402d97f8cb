"""``OMRPathFollow-v0``: path following of a three-wheeled omnidirectional robot."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from omr_gym.backend import MATH, NUMPY
from omr_gym.control_law import ControlGains, max_feasible_speed
from omr_gym.dynamics import Integrator, LawEvaluation, advance, evaluate_law
from omr_gym.paths import Path, make_path, random_closed_curve
from omr_gym.robot import RobotParams
from omr_gym.saturation import Saturation, saturate
from omr_gym.scenarios import SCENARIOS

__all__ = ["EnvConfig", "OMRPathFollowEnv"]

OBSERVATIONS = ("errors", "extended")
RANDOM_START = {"x_e": 0.4, "y_e": 0.7, "theta_e": math.pi / 2}  # half-widths of U(-w, w)
LOOKAHEAD = (0.25, 0.5)  # m ahead of the virtual vehicle, extended observation
KAPPA_BOUND = 20.0  # 1/m, extended observation bound on curvature and d theta_d / ds
RESET_OPTIONS = ("scenario", "pose", "s")


@dataclass(frozen=True)
class EnvConfig:
    """Everything that fixes the closed loop; agents (the MPC) read it from ``env.config``.

    Units: m, s, rad.  ``Q`` and ``R`` weigh the stage cost x^T Q x + R (u_R - u_ref)^2.
    """

    robot: RobotParams
    gains: ControlGains
    u_ref: float
    u_max: float
    dt: float
    integrator: Integrator
    saturation: Saturation
    priority_share: float
    Q: tuple[float, float, float]
    R: float
    wheel_penalty: float
    max_distance: float
    observation: str


class OMRPathFollowEnv(gym.Env):
    """
    ## Description

    A three-wheeled omnidirectional mobile robot follows a reference path with the
    path-following law of Oftadeh et al. as used in "Path Following and Velocity Optimizing
    for an Omnidirectional Mobile Robot" (Eq. 9).  The law steers; the agent chooses only
    the forward velocity u_R.  Each wheel speed the law commands is u_R times a function of
    the state, and every wheel is limited to |q_i| <= q_max = 0.3 m/s: too fast a u_R in a
    tight turn saturates the wheels, the robot leaves the path, and the cost rises.

    ## Action Space

    ``Box(0, u_max, (1,), float32)``: the forward velocity u_R in m/s (``u_max`` = 0.4 m/s by
    default, the paper's Section 2 bound).  Values outside the box are clipped to it; a NaN,
    an infinity or a wrong shape raises ``ValueError`` and leaves the state unchanged.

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

    ``path``: ``"eight"``, ``"circle"``, ``"line"``, ``"random"``, a ``Path`` or an N x 2
    waypoint array; ``theta_d``: a number (constant, default 3 pi / 2), ``"tangent"`` or an
    ``Orientation``; ``saturation``: ``"clip"`` (default), ``"none"``, ``"scale"``,
    ``"priority"`` with ``priority_share`` in [0, 1]; ``robot``: ``RobotParams`` or a dict of
    its fields; ``q_max``; ``gains``: ``ControlGains`` or a dict; ``u_ref``; ``u_max``;
    ``dt``; ``integrator``: ``"euler"`` (paper) or ``"exact"``; ``Q``; ``R``;
    ``wheel_penalty``; ``max_distance``; ``observation``: ``"errors"`` or ``"extended"``;
    ``render_mode``: ``"rgb_array"`` or ``"human"``.

    ## Version History

    * v0: initial release.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 20}

    def __init__(
        self,
        path: Any = "eight",
        theta_d: Any = None,
        saturation: str | Saturation = "clip",
        priority_share: float = 0.5,
        robot: RobotParams | dict | None = None,
        q_max: float | None = None,
        gains: ControlGains | dict | None = None,
        u_ref: float = 0.2,
        u_max: float = 0.4,
        dt: float = 0.05,
        integrator: str | Integrator = "euler",
        Q: tuple[float, float, float] = (0.1, 1.0, 0.1),
        R: float = 0.01,
        wheel_penalty: float = 0.0,
        max_distance: float = 1.5,
        observation: str = "errors",
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}; valid choices: {self.metadata['render_modes']}"
            )
        self.config = make_config(
            saturation=saturation, priority_share=priority_share, robot=robot, q_max=q_max,
            gains=gains, u_ref=u_ref, u_max=u_max, dt=dt, integrator=integrator, Q=Q, R=R,
            wheel_penalty=wheel_penalty, max_distance=max_distance, observation=observation,
        )
        self._theta_d = theta_d
        self._random_path = isinstance(path, str) and path == "random"
        self.path: Path = self._make_path(path, rng=0)
        self.render_mode = render_mode
        self._renderer = None

        self.observation_space = observation_space(self.config)
        self.action_space = action_space(self.config)
        self._obs_low = self.observation_space.low.tolist()
        self._obs_high = self.observation_space.high.tolist()
        self._state = None  # (x, y, theta, s) in float64

    # ------------------------------------------------------------------ helpers
    def _make_path(self, spec, rng) -> Path:
        return make_env_path(spec, self._theta_d, rng)

    def _evaluate(self) -> None:
        cfg = self.config
        x, y, theta, s = self._state
        self._ev = evaluate_law(x, y, theta, s, self.path, cfg.robot, cfg.gains, MATH)
        self._u_feasible = max_feasible_speed(self._ev.law, cfg.robot.q_max, MATH)

    def _observation(self) -> np.ndarray:
        return observe(self.config, self.path, self._ev, self._state[2], self._state[3],
                       self._u_feasible, self._obs_low, self._obs_high, MATH)

    def _state_info(self) -> dict[str, Any]:
        x, y, theta, s = self._state
        ev = self._ev
        return {
            "s": s,
            "pose": np.array([x, y, theta]),
            "tracking_errors": np.array([ev.x_e, ev.y_e, ev.theta_e]),
            "max_feasible_speed": self._u_feasible,
        }

    # ------------------------------------------------------------------ API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        options = check_reset_options(options)  # first: a bad option changes nothing
        super().reset(seed=seed)
        if self._random_path:
            self.path = self._make_path("random", rng=self.np_random)
        self._state = initial_state(self.path, self.np_random, options)
        self._s_start = self._state[3]
        if self._renderer is not None:
            self._renderer.new_episode()
        self._evaluate()
        info = self._state_info()
        info["path"] = self.path
        if self.render_mode == "human":
            self.render()
        return self._observation(), info

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        u_R = self._check_action(action)
        cfg = self.config
        ev = self._ev
        x, y, theta, s = self._state
        cost_tracking, cost_speed, cost_wheel, saturated = stage_cost(cfg, ev, u_R, MATH)
        # Every strategy leaves feasible wheel speeds unchanged (tested), so the saturation
        # function is only called when a wheel is over the limit (exactly: ``saturated``
        # allows 1e-9 of round-off for counting, the applied speeds allow none).
        law = ev.law
        over = max(abs(law.q1), abs(law.q2), abs(law.q3)) * u_R > cfg.robot.q_max
        nx, ny, nth, ns, q_cmd, q_app, body = advance(
            x, y, theta, s, u_R, law, cfg.robot, cfg.dt, cfg.integrator,
            self._saturate if over else None, MATH)
        q_cmd = np.array(q_cmd)
        q_app = np.array(q_app, dtype=float)

        self._state = (float(nx), float(ny), float(nth), float(ns))
        self._evaluate()
        info = self._state_info()
        u, v, omega = body
        info.update(
            wheel_speeds_commanded=q_cmd,
            wheel_speeds_applied=q_app,
            body_velocity=np.array([u, v, omega]),
            saturated=saturated,
            speed=math.hypot(u, v),
            virtual_vehicle_speed=ev.law.k_s * u_R,
            action=u_R,
            cost_tracking=cost_tracking,
            cost_speed=cost_speed,
            cost_wheel=cost_wheel,
        )
        reward = -(cost_tracking + cost_speed + cost_wheel)
        off_path, at_end = episode_end(cfg, self.path, self._ev, self._state[3], MATH)
        info["off_path"], info["path_end"] = off_path, at_end
        if self.render_mode == "human":
            self.render()
        return self._observation(), float(reward), bool(off_path or at_end), False, info

    def _saturate(self, q: np.ndarray) -> np.ndarray:
        cfg = self.config
        return saturate(q, cfg.saturation, cfg.robot, cfg.priority_share)

    def _check_action(self, action) -> float:
        if isinstance(action, np.ndarray) and action.shape == (1,):
            value = float(action[0])
        else:
            try:
                a = np.asarray(action, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"action must be a number (u_R in m/s), got {action!r}") from None
            if a.shape not in ((), (1,)):
                raise ValueError(
                    f"action must be a single forward velocity u_R (shape (1,) or scalar), got shape {a.shape}")
            value = float(a.reshape(()))
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        return min(max(value, 0.0), self.config.u_max)

    @property
    def state(self) -> tuple[float, float, float, float] | None:
        """(x, y, theta, s): the robot pose in m, m, rad and the virtual vehicle's arc length."""
        return self._state

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array'")
            return None
        from omr_gym.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.path, self.config.robot, human=self.render_mode == "human")
        self._renderer.path = self.path
        frame = self._renderer.draw(self._state, self._ev.frame)
        return frame if self.render_mode == "rgb_array" else None

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# ---------------------------------------------------------------------------------------
# Pieces shared with the batched env (omr_gym.vector_env), written once and element-wise:
# the single env calls them on Python floats (xp=MATH), the batched env on NumPy arrays
# (xp=NUMPY), so both compute the same start, observation, cost and episode end.
# ---------------------------------------------------------------------------------------


def make_config(
    saturation: str | Saturation = "clip",
    priority_share: float = 0.5,
    robot: RobotParams | dict | None = None,
    q_max: float | None = None,
    gains: ControlGains | dict | None = None,
    u_ref: float = 0.2,
    u_max: float = 0.4,
    dt: float = 0.05,
    integrator: str | Integrator = "euler",
    Q: tuple[float, float, float] = (0.1, 1.0, 0.1),
    R: float = 0.01,
    wheel_penalty: float = 0.0,
    max_distance: float = 1.5,
    observation: str = "errors",
) -> EnvConfig:
    """The validated :class:`EnvConfig` for the env's keyword arguments (see its docstring)."""
    robot = _as_dataclass(RobotParams, robot, "robot")
    if q_max is not None:
        robot = replace(robot, q_max=_positive("q_max", q_max))
    gains = _as_dataclass(ControlGains, gains, "gains")
    Q = tuple(float(q) for q in np.asarray(Q, dtype=float).ravel())
    if len(Q) != 3 or not all(math.isfinite(q) and q >= 0 for q in Q):
        raise ValueError(f"Q must be three non-negative weights (diagonal), got {Q!r}")
    if observation not in OBSERVATIONS:
        raise ValueError(f"unknown observation {observation!r}; valid choices: {OBSERVATIONS}")
    u_max = _positive("u_max", u_max)
    u_ref = _positive("u_ref", u_ref)
    if u_ref > u_max:
        raise ValueError(f"u_ref ({u_ref}) must not exceed u_max ({u_max})")
    share = float(priority_share)
    if not (math.isfinite(share) and 0.0 <= share <= 1.0):
        raise ValueError(f"priority_share must lie in [0, 1], got {priority_share!r}")
    return EnvConfig(
        robot=robot,
        gains=gains,
        u_ref=u_ref,
        u_max=u_max,
        dt=_positive("dt", dt),
        integrator=Integrator.parse(integrator),
        saturation=Saturation.parse(saturation),
        priority_share=share,
        Q=Q,
        R=_non_negative("R", R),
        wheel_penalty=_non_negative("wheel_penalty", wheel_penalty),
        max_distance=_positive("max_distance", max_distance),
        observation=observation,
    )


def observation_space(config: EnvConfig) -> spaces.Box:
    """The float32 observation Box of one env (the env docstring's table)."""
    d = 2.0 * config.max_distance
    low = [-d, -d, -math.pi]
    high = [d, d, math.pi]
    if config.observation == "extended":
        low += [-1.0, -1.0] + [-KAPPA_BOUND] * 4 + [0.0]
        high += [1.0, 1.0] + [KAPPA_BOUND] * 4 + [5.0]
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32))


def action_space(config: EnvConfig) -> spaces.Box:
    """The forward velocity u_R in [0, u_max] m/s."""
    return spaces.Box(np.float32(0.0), np.float32(config.u_max), shape=(1,), dtype=np.float32)


def make_env_path(spec, theta_d, rng) -> Path:
    """The path for the env arguments ``path=spec`` and ``theta_d``; ``"random"`` draws a
    curve from ``rng`` (a Generator or a seed)."""
    if isinstance(spec, Path):
        if theta_d is not None:
            raise ValueError("give theta_d to the Path object itself when passing a Path")
        return spec
    orientation = theta_d
    if orientation == "tangent":
        from omr_gym.paths import TangentOrientation

        orientation = TangentOrientation()
    if isinstance(spec, str) and spec == "random":
        return random_closed_curve(rng, orientation=orientation)
    return make_path(spec, orientation=orientation)


def check_reset_options(options: dict | None) -> dict:
    """A validated copy of the reset options, with ``"pose"`` as a float tuple and ``"s"``
    as a float.  Every bad option raises ``ValueError`` here, before a reset changes anything
    (generator, path or state)."""
    options = {} if options is None else dict(options)
    unknown = set(options) - set(RESET_OPTIONS)
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; valid keys: {RESET_OPTIONS}")
    scenario = options.get("scenario")
    if scenario is not None and scenario not in SCENARIOS and scenario != "random":
        raise ValueError(f"unknown scenario {scenario!r}; valid choices: {[*SCENARIOS, 'random']}")
    if "s" in options:
        options["s"] = _finite_scalar("s", options["s"])
    if "pose" in options:
        try:
            p = np.asarray(options["pose"], dtype=float)
        except (TypeError, ValueError):
            p = np.array([np.nan])
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"options['pose'] must be three finite numbers (x, y, theta), got {options['pose']!r}")
        options["pose"] = tuple(float(v) for v in p)
    return options


def initial_state(path: Path, rng: np.random.Generator, options: dict) -> tuple[float, float, float, float]:
    """The start (x, y, theta, s0) in m, m, rad, m for checked reset ``options``.

    A named scenario fixes it; otherwise s0 and the error are drawn from ``rng`` (the env
    docstring, "Starting State"); ``"pose"`` and ``"s"`` override either.
    """
    scenario = options.get("scenario")
    if scenario in SCENARIOS:
        sc = SCENARIOS[scenario]
        s0 = sc.s0
        theta_d0 = path.frame(s0, MATH).theta_d
        pose = (sc.x, sc.y, sc.initial_theta(theta_d0))
    else:
        L = path.length
        s0 = float(rng.uniform(0.0, L if path.closed else 0.3 * L))
        f = path.frame(np.array(s0))
        ex, ey, et = (rng.uniform(-w, w) for w in RANDOM_START.values())
        c, sn = math.cos(float(f.phi)), math.sin(float(f.phi))
        pose = (float(f.x) + c * ex - sn * ey, float(f.y) + sn * ex + c * ey,
                float(f.theta_d) + et)
    if "s" in options:
        s0 = options["s"]
    if "pose" in options:
        pose = options["pose"]
    return float(pose[0]), float(pose[1]), float(pose[2]), float(s0)


def observe(config: EnvConfig, path: Path, ev: LawEvaluation, theta, s, u_feasible,
            low, high, xp=NUMPY) -> np.ndarray:
    """The float32 observation for the law evaluated at heading ``theta`` and arc length
    ``s`` (``u_feasible`` the largest feasible u_R), clipped to [low, high] so that even a
    terminal observation lies inside the (finite) space.

    On floats (xp=MATH) it returns shape (n,); on arrays of shape (N,), shape (N, n).
    """
    obs = [ev.x_e, ev.y_e, ev.theta_e]
    if config.observation == "extended":
        rel = ev.frame.phi - theta
        obs += [xp.cos(rel), xp.sin(rel), ev.frame.kappa,
                *(path.frame(s + d, xp).kappa for d in LOOKAHEAD),
                ev.frame.dtheta_d, u_feasible / config.u_ref]
    if xp.name == "math":
        return np.array([min(max(o, lo), hi) for o, lo, hi in zip(obs, low, high, strict=True)], dtype=np.float32)
    return np.clip(np.stack(obs, axis=-1), low, high).astype(np.float32)


def stage_cost(config: EnvConfig, ev: LawEvaluation, u_R, xp=NUMPY):
    """(cost_tracking, cost_speed, cost_wheel, saturated) of a step with forward velocity
    u_R (m/s) from the law evaluated at the sampling instant; the reward is minus the sum
    of the three costs, ``saturated`` says whether a commanded |q_i| exceeds q_max."""
    law, q_max = ev.law, config.robot.q_max
    qw = config.Q
    cost_tracking = qw[0] * ev.x_e**2 + qw[1] * ev.y_e**2 + qw[2] * ev.theta_e**2
    cost_speed = config.R * (u_R - config.u_ref) ** 2
    peak = xp.maximum(xp.maximum(xp.abs(law.q1), xp.abs(law.q2)), xp.abs(law.q3)) * u_R
    saturated = peak > q_max * (1.0 + 1e-9)
    if xp.name == "math" and not (config.wheel_penalty and saturated):
        return cost_tracking, cost_speed, 0.0, saturated
    e1, e2, e3 = (xp.maximum(xp.abs(q * u_R) - q_max, 0.0) for q in (law.q1, law.q2, law.q3))
    cost_wheel = config.wheel_penalty * (e1 * e1 + e2 * e2 + e3 * e3)
    return cost_tracking, cost_speed, cost_wheel, saturated


def episode_end(config: EnvConfig, path: Path, ev: LawEvaluation, s, xp=NUMPY):
    """(off_path, path_end) after a step: the robot is farther than ``max_distance`` from
    its virtual vehicle (or its state is NaN), or s reached the end of an open path."""
    near = xp.sqrt(ev.x_e * ev.x_e + ev.y_e * ev.y_e) <= config.max_distance
    off_path = xp.where(near, False, True)
    at_end = (s >= path.length) & (not path.closed)
    return off_path, at_end


def _positive(name: str, value) -> float:
    v = _finite_scalar(name, value)
    if v <= 0:
        raise ValueError(f"{name} must be positive, got {value!r}")
    return v


def _non_negative(name: str, value) -> float:
    v = _finite_scalar(name, value)
    if v < 0:
        raise ValueError(f"{name} must be non-negative, got {value!r}")
    return v


def _finite_scalar(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return v


def _as_dataclass(cls, value, name):
    if value is None:
        return cls()
    if isinstance(value, cls):
        return value
    if isinstance(value, dict):
        fields = set(cls.__dataclass_fields__)
        unknown = set(value) - fields
        if unknown:
            raise ValueError(f"unknown {name} fields {sorted(unknown)}; valid fields: {sorted(fields)}")
        return cls(**value)
    raise ValueError(f"{name} must be a {cls.__name__} or a dict of its fields, got {value!r}")
