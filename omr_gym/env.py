"""``OMRPathFollow-v0``: path following of a three-wheeled omnidirectional robot."""

from __future__ import annotations

import math
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from omr_gym.backend import MATH, Triple, new_named
from omr_gym.closed_loop import draw_path, make_env_path, path_choices, standstill_steps
from omr_gym.config import ActionScale, EnvConfig, Observation, make_config
from omr_gym.control_law import LawOutput, tracking_errors
from omr_gym.cost import StageCost, over_limit
from omr_gym.dynamics import Advance, Drive, LawEvaluation, State, drive_wheels, ideal_drive
from omr_gym.info import float_info, float_truth
from omr_gym.kernel import Stages, env_stages
from omr_gym.observation import action_space, observation_space, speed_from_action
from omr_gym.paths import Path
from omr_gym.perturbation import PlantState, measure
from omr_gym.saturation import saturation_function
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
    give ``"pose"`` (x, y, theta), ``"errors"`` (x_e, y_e, theta_e: the start's path-frame
    error at s0) and ``"s"``.  On ``path="random"`` every reset draws a new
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
        self._unit_actions = self.config.action_scale is ActionScale.UNIT
        self._u_max = self.config.u_max
        self._standstill = 0  # consecutive steps at a standstill (closed_loop.standstill_steps)
        cfg = self.config
        self._saturation = saturation_function(cfg.saturation, cfg.robot, cfg.priority_share)  # bound once
        # The robot: the paper's (the identity case of every perturbation stage) or a perturbed
        # one, whose draws, commands in flight and pose noise PlantState keeps (docs/robustness.md).
        self._plant = None if cfg.plant.nominal else PlantState(cfg.plant, cfg.robot, cfg.dt, 1)
        self._history = cfg.observation is Observation.EXTENDED_HISTORY and self._plant is not None
        self._drive = ideal_drive(cfg.robot)  # the episode's wheels; a perturbed robot's are drawn at reset
        self._q_max = cfg.robot.q_max  # the paper's robot's info["truth"] constants
        self._wheel_distance = cfg.robot.wheel_distance
        self._state: State | None = None  # the true (x, y, theta, s), float64
        self._measured: State | None = None  # what the robot measures (the true state when nominal)
        self._ev: LawEvaluation | None = None  # the law at the measured state: what the robot computes
        self._true_ev: LawEvaluation | None = None  # the same law with the true errors: what happens
        self._u_feasible = math.inf
        self._obs: np.ndarray | None = None  # the observation at the measured state, until handed out
        self._path_stages: dict[int, tuple[Path, Stages]] = {}  # a path choice's, by the path's identity
        self._stages = self._compiled_stages()  # the maths compiled for the path and config (omr_gym.kernel)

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
        state = State(*initial_state(self.path, self.np_random, options))
        self._standstill = 0
        if self._renderer is not None:
            self._renderer.new_episode()
        if self._plant is not None:  # after the start: a seed gives the same start under every preset
            self._plant.reset(0, self.np_random)
            self._drive = self._plant.drive((0.0, 0.0, 0.0), 0)
        self._sense(state)
        info = self._info()  # nothing has moved yet
        info["path"] = self.path
        if self.render_mode == "human":
            self.render()
        return self._observe(), info

    def step(self, action: Any) -> tuple[np.ndarray, SupportsFloat, bool, bool, dict[str, Any]]:
        """Apply u_R = ``action`` (m/s) for one sampling period; returns Gymnasium's 5-tuple.

        One path through named stages, for the paper's robot and every perturbation alike:
        the action (:meth:`_check_action`), the actuation delay, the stage cost on what really
        happens, the plant's motion (:func:`omr_gym.dynamics.advance` with the episode's
        :class:`~omr_gym.dynamics.Drive`), the sensing and the law at the new state
        (:meth:`_sense`), the episode's end, the info (:meth:`_info`) and the observation
        (:meth:`_observe`).  On the paper's robot every perturbation stage is the identity.
        """
        ev, true_ev, state = self._ev, self._true_ev, self._state
        if ev is None or true_ev is None or state is None:
            raise RuntimeError("call reset() before step()")
        cfg, plant = self.config, self._plant
        u_R = self._check_action(action)
        u_act = u_R if plant is None or not plant.settings.delay_steps else float(plant.send(np.array((u_R,)))[0])
        drive, stages = self._drive, self._stages
        cost = stages.cost(true_ev, u_act, None if plant is None else drive.limit_ratio * cfg.robot.q_max)
        moved = stages.move(state, u_act, ev.law, drive)
        x, y, theta, s, _, _, _, _, _ = moved
        believed = None if plant is None else self._plant_step(ev, u_act, moved, drive)
        s = float(s)
        true_new = self._sense(new_named(State, (float(x), float(y), float(theta), s)))
        off_path, path_end = stages.end(true_new, s)
        # the u_R chosen is info["action"] (under a delay it acts later)
        info = self._info(ev.law, u_act, moved, believed, cost, u_R, off_path, path_end)
        if self.render_mode == "human":
            self.render()
        return self._observe(), -cost.total, bool(off_path or path_end), False, info

    # ------------------------------------------------------------------ stages
    def _plant_step(self, ev: LawEvaluation, u_act: float, moved: Advance, drive: Drive) -> tuple[Triple, Triple]:
        """A perturbed robot's step: its motors' new state and its nominal model's view of the step.

        Returns the wheel speeds applied and the body velocity as the controller's nominal
        model sees them (the strategy at the nominal limit and nominal P(0)).
        """
        if drive.lag is not None:  # the motors' state at the end of the step
            m1, m2, m3 = moved.motor
            self._drive = drive._replace(motor=(float(m1), float(m2), float(m3)))
        _, applied, _, _, body = drive_wheels(ev.law, u_act, self.config.robot, self._saturation, None, MATH)
        return applied, body

    def _sense(self, state: State) -> LawEvaluation:
        """Take the true state: measure the pose, evaluate the law there and the true errors (returned)."""
        plant = self._plant
        if self.path is not self._stages_path:  # a new path (a reset's draw, or set by hand): compiled again
            self._stages = self._compiled_stages()
        self._state = measured = state
        if plant is not None:
            noise = plant.noise(_FIRST, (self.np_random,))[:, 0].tolist()
            measured = State(*measure(state.x, state.y, state.theta, noise, plant.settings), state.s)
        self._measured = measured
        ev, self._u_feasible, self._obs = self._stages.law(measured)
        self._ev = true_ev = ev
        if plant is not None:
            x_e, y_e, theta_e = tracking_errors(state.x, state.y, state.theta, ev.frame, MATH)
            true_ev = ev._replace(x_e=x_e, y_e=y_e, theta_e=theta_e)
        self._true_ev = true_ev
        return true_ev

    def _info(
        self,
        law: LawOutput | None = None,
        u_act: float = 0.0,
        moved: Advance | None = None,
        believed: tuple[Triple, Triple] | None = None,
        cost: StageCost | None = None,
        action: float = 0.0,
        off_path: bool = False,
        path_end: bool = False,
    ) -> dict[str, Any]:
        """The info at the measured state (the state keys), the step's keys and ``info["truth"]``.

        Every array of the info is a view of one new float64 array (one allocation, not
        eleven); on the paper's robot the truth's arrays are the measured keys' own (shared,
        not copied).  At reset no argument is given; on a step: the law at the sampling
        instant, u_R acting, the step, the perturbed robot's believed (applied, body) (None
        on the paper's robot), its cost, the u_R chosen and the episode-end flags.
        """
        ev, plant = self._ev, self._plant
        assert ev is not None
        if plant is None and law is not None and cost is not None:  # a step of the paper's robot: one stage
            return self._stages.info(
                self._measured, ev, self._u_feasible, moved, cost, u_act, law.k_s, action, off_path, path_end
            )
        x, y, theta, s = self._measured  # type: ignore[misc]
        if plant is None:  # at reset: nothing has moved yet; the measured keys are the true ones (shared)
            q_max, wheel_distance = self._q_max, self._wheel_distance
            a = np.array((x, y, theta, ev.x_e, ev.y_e, ev.theta_e, *_NOMINAL_AT_REST), _FLOAT64)
            pose, errors, wheels, body, traction = a[:3], a[3:6], a[6:9], a[9:12], a[12:]
            truth = float_truth(pose, errors, q_max, wheel_distance, traction, wheels, wheels, wheels, body, False)
            return float_info(s, pose, errors, self._u_feasible, truth)
        state, tev, drive = self._state, self._true_ev, self._drive
        assert state is not None and tev is not None
        q_max = drive.limit_ratio * self.config.robot.q_max  # the true limit
        head = (x, y, theta, ev.x_e, ev.y_e, ev.theta_e, state.x, state.y, state.theta, tev.x_e, tev.y_e, tev.theta_e)
        if law is None or moved is None or cost is None or believed is None:  # at reset
            a = np.array((*head, *drive.traction, *_PERTURBED_AT_REST), _FLOAT64)
            pose, errors, true_pose, true_errors, traction = a[:3], a[3:6], a[6:9], a[9:12], a[12:15]
            applied, motor, effective, body = a[15:18], a[18:21], a[21:24], a[24:]
            truth = float_truth(
                true_pose, true_errors, q_max, drive.wheel_distance, traction, applied, motor, effective, body, False
            )
            return float_info(s, pose, errors, self._u_feasible, truth)
        q_believed, w_believed = believed  # floats: the nominal model's applied speeds and body velocity
        u, v, _ = w_believed
        _, _, _, _, q_c, q_a, q_m, q_e, w = moved  # and the plant's
        a = np.array((*head, *drive.traction, *q_a, *q_m, *q_e, *w, *q_c, *q_believed, *w_believed), _FLOAT64)
        pose, errors, true_pose, true_errors, traction = a[:3], a[3:6], a[6:9], a[9:12], a[12:15]
        applied, motor, effective, body = a[15:18], a[18:21], a[21:24], a[24:27]
        saturated = bool(over_limit(law, u_act, q_max))
        truth = float_truth(
            true_pose, true_errors, q_max, drive.wheel_distance, traction, applied, motor, effective, body, saturated
        )
        return float_info(
            s, pose, errors, self._u_feasible, truth, a[27:30], a[30:33], a[33:], u, v, u_act, law.k_s, action, cost,
            off_path, path_end,
        )  # fmt: skip

    def _compiled_stages(self) -> Stages:
        """The stages for the current path: compiled again for a new one, kept for a path of the choices."""
        path = self._stages_path = self.path
        kept = self._path_stages.get(id(path))
        if kept is not None and kept[0] is path:
            return kept[1]
        previous = getattr(self, "_stages", None)  # the cost, motion and info do not depend on the path
        stages = env_stages(
            self.config, path, self._saturation, self._plant is None, self._obs_low, self._obs_high, previous
        )
        if self._choices is not None and any(path is choice for choice in self._choices):  # it comes again
            self._path_stages[id(path)] = (path, stages)
        return stages

    def __getstate__(self) -> dict[str, Any]:
        """The env without its compiled stages (code does not pickle); :meth:`__setstate__` compiles them again."""
        state = self.__dict__.copy()
        state["_stages"] = state["_stages_path"] = None
        state["_path_stages"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._stages = self._compiled_stages()

    def _observe(self) -> np.ndarray:
        """The observation at the measured state (with the commands in flight if asked for).

        The law's stage computed it with the law (:class:`~omr_gym.kernel.Stages`); it is
        handed out once, and made again if asked for again (a caller may edit what it got).
        """
        obs = self._obs
        if obs is not None:
            self._obs = None
            return obs
        measured, ev, plant = self._measured, self._ev, self._plant
        assert measured is not None and ev is not None
        history = plant.in_flight[0].tolist() if self._history and plant is not None else None
        return self._stages.observe(ev, measured.theta, measured.s, self._u_feasible, history)

    def _check_action(self, action: Any) -> float:
        if isinstance(action, np.ndarray) and action.shape == (1,) and action.dtype.kind == "f":
            value = float(action.item())  # item(): the element as a Python float, without a NumPy scalar
        else:
            value = _scalar_action(action)
        if not math.isfinite(value):
            raise ValueError(f"action must be finite, got {value!r}")
        # Clipped to the action space: min(max(value, low), high), written out.
        if self._unit_actions:
            value = -1.0 if -1.0 > value else value
            u_R = float(speed_from_action(self.config, 1.0 if 1.0 < value else value))
        else:
            u_max = self._u_max
            value = 0.0 if 0.0 > value else value
            u_R = u_max if u_max < value else value
        self._standstill = standstill_steps(self._standstill, u_R, self.config)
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


#: The float64 dtype as an object: passed by position, the quickest ``np.array`` call.
_FLOAT64 = np.dtype(float)
#: The paper's robot's truth at reset after the pose and errors: wheel speeds and body velocity
#: at rest, full traction.
_NOMINAL_AT_REST = (0.0,) * 6 + (1.0,) * 3
#: A perturbed robot's at reset after its poses, errors and traction: the four wheel and body fields at rest.
_PERTURBED_AT_REST = (0.0,) * 12
#: The single env's index in its PlantState.
_FIRST = np.zeros(1, dtype=np.int64)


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
