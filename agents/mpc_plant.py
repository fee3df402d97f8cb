"""The MPC expert with a plant-aware prediction model: delay, motor lag, traction, limit, geometry.

:class:`PlantMPCAgent` is :class:`agents.mpc.MPCAgent` whose horizon predicts the robot
through a :class:`PlantModel` (docs/robustness.md has the plant, docs/mpc.md, "The
plant-aware MPC", the design):

- **delay** d: the first d inputs of the horizon are the commands already sent (the agent
  keeps its own queue of them); they are parameters, the solver chooses the other N - d;
- **motor lag** tau: the three motor speeds are predicted states, from the agent's own
  estimate, which it tracks from its commands and the measured states with the env's own
  motor update (exact when the model is the plant's);
- **traction** c_i, the **wheel limit** the strategy saturates at and the **wheel
  distance** L_w: parameters of the prediction (so one compiled model serves every episode
  on a path).

The prediction is :func:`omr_gym.dynamics.evaluate_law` and
:func:`omr_gym.perturbation.plant_advance` evaluated on CasADi symbols: the functions the
env runs on floats (one source of truth).  It applies no saturation: the wheel constraint
keeps the commanded wheels u_k g(z_k) within the limit the agent believes in, for the
inputs it chooses (k = d..N-1); the commands in flight were chosen under the same limit for
the predicted state.

A model equal to the nominal robot (no delay, no lag, traction 1, the nominal q_max and L_w)
takes :class:`agents.mpc.MPCAgent`'s own model and code path: the agent is then MPC15 bit for
bit.  The agent never reads ``info["truth"]``: the model is given, by :meth:`set_plant` (the
oracle wrapper ``harness.oracle`` hands it the episode's true plant) or the constructor (the
deployable robust variant, :func:`robust_plant`).
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from agents.mpc import (
    HorizonExpressions,
    MPCAgent,
    MPCSettings,
    _Model,
    _Problem,
    _problem_for_env,
    _terminal_function,
    read_state,
)
from omr_gym.backend import MATH, casadi_ops
from omr_gym.control_law import max_feasible_speed
from omr_gym.dynamics import evaluate_law
from omr_gym.guard import guard_speed
from omr_gym.perturbation import PRESETS, Perturbation, PerturbationPreset, Wheels, lag_factors, plant_advance
from omr_gym.robot import RobotParams
from omr_gym.saturation import Saturation, saturate

__all__ = ["ROBUST_MARGINS", "PlantMPCAgent", "PlantModel", "robust_margin", "robust_plant"]


def _positive(value: Any) -> bool:
    return bool(
        isinstance(value, (int, float, np.integer, np.floating))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    )


@dataclass(frozen=True)
class PlantModel:
    """What the agent believes about the robot (docs/robustness.md, "The model").

    Attributes:
        delay_steps: d, whole sampling steps between choosing u_R and its acting.
        motor_time_constant: tau in s of the first-order wheel motor lag (0: none).
        traction: the three traction factors c_i (ground speed / wheel speed).
        q_max: the wheel limit in m/s the strategy saturates at; None for the nominal q_max.
        wheel_distance: L_w in m; None for the nominal one.
    """

    delay_steps: int = 0
    motor_time_constant: float = 0.0
    traction: tuple[float, float, float] = (1.0, 1.0, 1.0)
    q_max: float | None = None
    wheel_distance: float | None = None

    def __post_init__(self) -> None:
        d = self.delay_steps
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 0:
            raise ValueError(f"PlantModel.delay_steps must be an integer >= 0 (steps), got {d!r}")
        object.__setattr__(self, "delay_steps", int(d))
        tau = self.motor_time_constant
        if not (tau == 0 or _positive(tau)) or isinstance(tau, bool):
            raise ValueError(f"PlantModel.motor_time_constant must be a finite time >= 0 in s, got {tau!r}")
        object.__setattr__(self, "motor_time_constant", float(tau))
        try:
            traction = tuple(float(c) for c in np.asarray(self.traction, dtype=float).ravel())
        except (TypeError, ValueError):
            traction = ()
        if len(traction) != 3 or not all(_positive(c) for c in traction):
            raise ValueError(f"PlantModel.traction must be three positive finite factors, got {self.traction!r}")
        object.__setattr__(self, "traction", traction)
        for name, unit in (("q_max", "m/s"), ("wheel_distance", "m")):
            value = getattr(self, name)
            if value is not None:
                if not _positive(value):
                    raise ValueError(f"PlantModel.{name} must be None or a positive finite {unit}, got {value!r}")
                object.__setattr__(self, name, float(value))

    def limit(self, robot: RobotParams) -> float:
        """The wheel limit in m/s (the nominal q_max unless given)."""
        return robot.q_max if self.q_max is None else self.q_max

    def distance(self, robot: RobotParams) -> float:
        """The wheel distance L_w in m (the nominal one unless given)."""
        return robot.wheel_distance if self.wheel_distance is None else self.wheel_distance

    def is_nominal(self, robot: RobotParams) -> bool:
        """Whether the model is the nominal robot (the MPC then is :class:`MPCAgent` exactly)."""
        return (
            self.delay_steps == 0
            and self.motor_time_constant == 0.0
            and self.traction == (1.0, 1.0, 1.0)
            and self.limit(robot) == robot.q_max
            and self.distance(robot) == robot.wheel_distance
        )


#: The robust agent's wheel-limit margin per preset: it believes in q_max (1 - margin).
#: Chosen on training seeds (docs/mpc.md, "The plant-aware MPC"), never the evaluation seeds.
ROBUST_MARGINS: dict[PerturbationPreset, float] = {
    PerturbationPreset.NOMINAL: 0.0,
    PerturbationPreset.MILD: 0.025,
    PerturbationPreset.REALISTIC: 0.09,
    PerturbationPreset.HARSH: 0.18,
}


def robust_margin(perturbation: Perturbation) -> float:
    """The robust agent's wheel-limit margin for a perturbation's design ranges.

    A preset takes its entry of :data:`ROBUST_MARGINS`; other settings (a scaled preset, a
    dict) interpolate the table linearly in ``battery_sag`` (the range the margin is for),
    and beyond the harshest preset keep its margin-to-sag ratio.
    """
    for preset, settings in PRESETS.items():
        if settings == perturbation:
            return ROBUST_MARGINS[preset]
    points = sorted((PRESETS[p].battery_sag, m) for p, m in ROBUST_MARGINS.items())
    sag = perturbation.battery_sag
    if sag >= points[-1][0]:
        return min(points[-1][1] * sag / points[-1][0], 0.5)
    return float(np.interp(sag, [s for s, _ in points], [m for _, m in points]))


def robust_plant(perturbation: Perturbation, robot: RobotParams, margin: float | None = None) -> PlantModel:
    """The deployable model: what the robot's designers know, nothing drawn per episode.

    Args:
        perturbation: the plant's design ranges (``env.unwrapped.config.plant``); only the
            delay and the motor time constant (design constants of the control loop and the
            drive) and the range of the battery sag (through :func:`robust_margin`) are used.
        robot: the nominal robot (q_max).
        margin: the wheel-limit margin in [0, 1); None takes :func:`robust_margin`.

    Returns:
        The nominal traction (1) and L_w, the known delay and tau, and the wheel limit
        q_max (1 - margin).
    """
    m = robust_margin(perturbation) if margin is None else margin
    if isinstance(m, bool) or not (isinstance(m, (int, float)) and 0.0 <= m < 1.0):
        raise ValueError(f"the robust wheel-limit margin must lie in [0, 1), got {m!r}")
    return PlantModel(
        delay_steps=perturbation.delay_steps,
        motor_time_constant=perturbation.motor_time_constant,
        q_max=None if m == 0 else robot.q_max * (1.0 - m),
    )


class _Structure(NamedTuple):
    """What fixes the plant-aware NLP's shape: the delay and the lag factors (a, b) or None."""

    delay_steps: int
    lag: tuple[float, float] | None

    @property
    def n_state(self) -> int:
        """Predicted state: (x, y, theta, s) and, with a lag, the three motor speeds."""
        return 7 if self.lag is not None else 4

    @property
    def q_max_index(self) -> int:
        """The parameter vector: state, traction (3), L_w, the wheel limit, the commands in flight."""
        return self.n_state + 4


def _plant_stage_function(problem: _Problem, structure: _Structure, sym: Any) -> ca.Function:
    """One step of the closed loop on the plant model, with its Jacobians.

    (z, u, c) with c = (c_1, c_2, c_3, L_w) -> errors at z, wheel speeds per unit u_R at z,
    next z, and d errors / dz, d wheels / dz, d next / dz, d next / du.
    """
    cfg = problem.config
    xp = casadi_ops()
    z, u, c = sym.sym("z", structure.n_state), sym.sym("u"), sym.sym("c", 4)
    ev: Any = evaluate_law(z[0], z[1], z[2], z[3], problem.path, cfg.robot, cfg.gains, xp)
    motor = (z[4], z[5], z[6]) if structure.lag is not None else (0.0, 0.0, 0.0)
    wheels = Wheels(motor, structure.lag, 1.0, (c[0], c[1], c[2]), c[3])
    moved = plant_advance(z[0], z[1], z[2], z[3], u, ev.law, cfg.robot, cfg.dt, cfg.integrator, wheels, None, xp)
    e = ca.vertcat(ev.x_e, ev.y_e, ev.theta_e)
    g = ca.vertcat(ev.law.q1, ev.law.q2, ev.law.q3)
    nxt = [moved.x, moved.y, moved.theta, moved.s]
    if structure.lag is not None:
        nxt += list(moved.motor)
    z_next = ca.vertcat(*nxt)
    return ca.Function(
        "omr_plant_stage",
        [z, u, c],
        [e, g, z_next, ca.jacobian(e, z), ca.jacobian(g, z), ca.jacobian(z_next, z), ca.jacobian(z_next, u)],
    )


def _plant_horizon_expressions(problem: _Problem, sym: Any, structure: _Structure) -> HorizonExpressions:
    """The horizon through the plant model, with sensitivities by the chain rule.

    Steps 0..d-1 take the commands in flight (parameters), steps d..N-1 the N - d inputs;
    the wheel rows are those of the chosen inputs.  The cost has the errors at z_1..z_N and
    the terminal cost, as in :func:`agents.mpc._horizon_expressions`.
    """
    N, d, nz = problem.horizon, structure.delay_steps, structure.n_state
    n = N - d
    stage, terminal = _plant_stage_function(problem, structure, sym), _terminal_function(problem, sym)
    u, p = sym.sym("u", n), sym.sym("p", structure.q_max_index + 1 + d)
    z, c = p[0:nz], p[nz : nz + 4]
    in_flight = [p[structure.q_max_index + 1 + k] for k in range(d)]
    sqrt_q = ca.diag(ca.DM(np.sqrt(problem.Q)))
    Z = sym.zeros(nz, n)  # d z_k / d u: zero until the first chosen input acts
    res, jac_res, wheels, jac_wheels, states, errors = [], [], [], [], [z], []
    for k in range(N + 1):
        u_k = 0.0 if k == N else (in_flight[k] if k < d else u[k - d])
        e_k, g_k, z_next, de, dg, A, B = stage(z, u_k, c)
        errors.append(e_k)
        if k > 0:
            res.append(sqrt_q @ e_k)
            jac_res.append(sqrt_q @ (de @ Z))
        if k == N:
            t_N, dt_de = terminal(e_k)
            res.append(t_N)
            jac_res.append(dt_de @ (de @ Z))
            break
        if k >= d:
            unit = ca.DM.zeros(1, n)
            unit[k - d] = 1.0
            wheels.append(u_k * g_k)
            jac_wheels.append(u_k * (dg @ Z) + g_k @ unit)
            Z = A @ Z + B @ unit
        z = z_next
        states.append(z)
    return HorizonExpressions.stack(u, p, res, jac_res, wheels, jac_wheels, states, errors)


class PlantMPCAgent(MPCAgent):
    """The MPC whose horizon predicts the robot through a :class:`PlantModel`.

    Build it with :meth:`from_env` (``plant=``) or the constructor; ``set_plant`` replaces
    the model between ``reset()`` and the first ``act()`` of an episode.  ``stats()`` are
    :class:`MPCAgent`'s.
    """

    def __init__(self, env, settings: MPCSettings | None = None, plant: PlantModel | None = None) -> None:
        settings = MPCSettings() if settings is None else settings
        self._robot: RobotParams = env.unwrapped.config.robot
        self._plant = self._checked(PlantModel() if plant is None else plant, settings)
        self._structure = self._shape(self._plant, env.unwrapped.config.dt)
        self._queue: deque[float] = deque()
        self._motor: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._plant_models: dict[tuple[int, _Structure | None], tuple[Any, _Model]] = {}
        self._model_key: tuple[int, _Structure | None] | None = None
        cfg = env.unwrapped.config
        self._saturation = (
            None
            if cfg.saturation is Saturation.NONE
            else functools.partial(saturate, strategy=cfg.saturation, robot=cfg.robot, share=cfg.priority_share)
        )
        super().__init__(env, settings)
        if self.settings.solver != "sqp" and not self._plant.is_nominal(self._robot):
            raise ValueError(f"PlantMPCAgent needs MPCSettings.solver 'sqp', got {self.settings.solver!r}")

    @classmethod
    def from_env(cls, env, horizon: int = 15, plant: PlantModel | None = None, **settings) -> PlantMPCAgent:
        """A plant-aware MPC for ``env`` with horizon N = ``horizon`` steps and model ``plant``.

        Raises:
            ValueError: for an unknown or out-of-range setting, or a delay >= N.
        """
        valid = {f.name for f in fields(MPCSettings)}
        unknown = set(settings) - valid
        if unknown:
            raise ValueError(f"unknown MPC settings {sorted(unknown)}; valid: {sorted(valid)}")
        return cls(env, MPCSettings(horizon=horizon, **settings), plant)

    def _checked(self, plant: Any, settings: MPCSettings) -> PlantModel:
        if not isinstance(plant, PlantModel):
            raise ValueError(f"the plant model must be a PlantModel, got {plant!r}")
        if plant.delay_steps >= settings.horizon:
            raise ValueError(
                f"the plant's delay ({plant.delay_steps} steps) must be shorter than the horizon "
                f"({settings.horizon} steps): the MPC must choose at least one input"
            )
        return plant

    # ---------------------------------------------------------------- the model
    @property
    def plant(self) -> PlantModel:
        """The plant model the horizon predicts with."""
        return self._plant

    def set_plant(self, plant: PlantModel) -> None:
        """Predict with ``plant`` from now on: call it between ``reset()`` and the first ``act()``.

        Raises:
            ValueError: ``plant`` is not a :class:`PlantModel` or its delay is not shorter than
                the horizon.
            RuntimeError: the episode has started (the commands in flight would be lost).
        """
        plant = self._checked(plant, self.settings)
        if self._steps:
            raise RuntimeError("set_plant must be called between reset() and the first act() of an episode")
        if self.settings.solver != "sqp" and not plant.is_nominal(self._robot):
            raise ValueError(f"PlantMPCAgent needs MPCSettings.solver 'sqp', got {self.settings.solver!r}")
        self._plant = plant
        self._structure = self._shape(plant, self._env.config.dt)
        self.reset()

    def _shape(self, plant: PlantModel, dt: float) -> _Structure | None:
        """The NLP's shape, None for the nominal model (then :class:`MPCAgent`'s own NLP)."""
        if plant.is_nominal(self._robot):
            return None
        lag = lag_factors(Perturbation(motor_time_constant=plant.motor_time_constant), dt)
        return _Structure(plant.delay_steps, lag)

    @property
    def n_inputs(self) -> int:
        """The inputs the solver chooses: N minus the commands in flight."""
        return self.horizon - self._plant.delay_steps

    @property
    def in_flight(self) -> tuple[float, ...]:
        """The commands sent and not yet acting (m/s), the next to act first."""
        return tuple(self._queue)

    @property
    def motor_estimate(self) -> tuple[float, float, float]:
        """The estimated motor wheel speeds (m/s) at the current sampling instant."""
        return self._motor

    def reset(self) -> None:
        """Forget the warm start, the statistics, the commands in flight and the motor estimate."""
        super().reset()
        self._queue = deque([0.0] * self._plant.delay_steps)  # the robot starts at rest
        self._motor = (0.0, 0.0, 0.0)

    def _use_path(self, path) -> _Model:
        structure = self._structure
        key = (id(path), structure)
        if path is self._path and self._model is not None and self._model_key == key:
            return self._model
        entry = self._plant_models.get(key)
        if entry is None or entry[0] is not path:
            problem = _problem_for_env(self._env, self.settings, path)
            if structure is None:
                model = _Model(problem, self.settings)
            else:
                build = functools.partial(_plant_horizon_expressions, structure=structure)
                model = _Model(problem, self.settings, build, q_max_index=structure.q_max_index)
            if len(self._plant_models) >= 8:  # path="random" draws a new curve every reset
                self._plant_models.pop(next(iter(self._plant_models)))
            self._plant_models[key] = (path, model)
        else:
            model = entry[1]
        if path is not self._path or key != self._model_key:
            self._warm = None
        self._path, self._model, self._model_key = path, model, key
        return model

    @property
    def _current_path(self) -> Any:
        """The path of the current model (set by the act that uses it)."""
        return self._path if self._path is not None else self._env.path

    def _parameters(self, state: np.ndarray, structure: _Structure) -> np.ndarray:
        """The NLP's parameters: state, motors, traction, L_w, the believed limit, the queue."""
        robot = self._robot
        motors = self._motor if structure.lag is not None else ()
        return np.array(
            [
                *state,
                *motors,
                *self._plant.traction,
                self._plant.distance(robot),
                self._plant.limit(robot),
                *self._queue,
            ],
            dtype=float,
        )

    def _wheels(self, structure: _Structure) -> Wheels:
        robot = self._robot
        ratio = self._plant.limit(robot) / robot.q_max
        return Wheels(self._motor, structure.lag, ratio, self._plant.traction, self._plant.distance(robot))

    def _feasible_when_acting(self, state: np.ndarray, structure: _Structure) -> float:
        """The largest u_R within the believed limit at the state where the next command acts.

        The commands in flight are rolled on floats through the same model as the horizon
        (no saturation), so this is the prediction's z_d.
        """
        cfg, robot, path = self._env.config, self._robot, self._current_path
        x, y, theta, s = (float(v) for v in state)
        wheels = self._wheels(structure)
        for u_act in self._queue:
            ev = evaluate_law(x, y, theta, s, path, robot, cfg.gains, MATH)
            moved = plant_advance(x, y, theta, s, u_act, ev.law, robot, cfg.dt, cfg.integrator, wheels, None, MATH)
            x, y, theta, s = moved.x, moved.y, moved.theta, moved.s
            wheels = wheels._replace(motor=moved.motor)
        ev = evaluate_law(x, y, theta, s, path, robot, cfg.gains, MATH)
        return float(max_feasible_speed(ev.law, self._plant.limit(robot), MATH))

    def _after_sending(self, state: np.ndarray, u: float, structure: _Structure) -> None:
        """Track the motors (the env's update at the measured state) and the queue."""
        u_act = self._queue[0] if self._queue else u
        if structure.lag is not None:
            cfg, robot, path = self._env.config, self._robot, self._current_path
            x, y, theta, s = (float(v) for v in state)
            ev = evaluate_law(x, y, theta, s, path, robot, cfg.gains, MATH)
            wheels, sat = self._wheels(structure), self._saturation
            moved = plant_advance(x, y, theta, s, u_act, ev.law, robot, cfg.dt, cfg.integrator, wheels, sat, MATH)
            m1, m2, m3 = moved.motor
            self._motor = (float(m1), float(m2), float(m3))
        if self._queue:
            self._queue.append(u)
            self._queue.popleft()

    # ---------------------------------------------------------------- acting
    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """u_R in m/s for the measured state in ``info`` (see :meth:`MPCAgent.act`).

        With commands in flight the input chosen acts d steps later: the progress bound,
        the safe speed and the last guard use the largest feasible u_R (at the believed
        limit) at the predicted state where it acts.

        Raises:
            ValueError: if ``pose``, ``s`` or ``max_feasible_speed`` is missing or malformed.
        """
        structure = self._structure
        if structure is None:
            return super().act(observation, info)
        state, _ = read_state(info)
        path = info.get("path")
        model = self._use_path(path if path is not None else (self._path or self._env.path))
        u_max = model.problem.u_max
        u_feasible = self._feasible_when_acting(state, structure)
        safe = min(self.u_ref, u_feasible, u_max)
        floor = float(guard_speed(min(self._progress_speed, u_max), u_feasible, MATH))
        self._steps += 1
        sol = self._timed_solve(model, self._parameters(state, structure), safe, floor)
        u = float(guard_speed(self._accept(sol, safe, floor, u_max), u_feasible, MATH))
        self._after_sending(state, u, structure)
        return u

    def predict(self, pose, s: float, u_sequence) -> dict[str, np.ndarray]:
        """The model's prediction from (pose, s) with the current queue and motor estimate.

        Args:
            pose: (x, y, theta) in m, m, rad.
            s: the virtual vehicle's arc length in m.
            u_sequence: the ``n_inputs`` chosen inputs u_R in m/s (acting after the queue).

        Returns:
            ``states`` (N+1, 4), ``errors`` (N+1, 3), ``wheel_speeds`` (N - d, 3), the
            commanded wheels of the chosen inputs, and with a lag ``motors`` (N+1, 3).

        Raises:
            ValueError: if ``u_sequence`` does not have ``n_inputs`` entries.
        """
        structure = self._structure
        if structure is None:
            return super().predict(pose, s, u_sequence)
        u = np.asarray(u_sequence, dtype=float).ravel()
        if u.shape != (self.n_inputs,):
            raise ValueError(f"u_sequence must have the {self.n_inputs} chosen inputs, got shape {u.shape}")
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        states, errors, wheels = self.model.rollout(u, self._parameters(state, structure))
        states = np.array(states).T
        out = {"states": states[:, :4], "errors": np.array(errors).T, "wheel_speeds": np.array(wheels).T}
        if structure.lag is not None:
            out["motors"] = states[:, 4:]
        return out

    def solve(self, pose, s: float, u0=None):
        """Solve once from (pose, s) with the current queue and motors (no state change)."""
        structure = self._structure
        if structure is None:
            return super().solve(pose, s, u0)
        n = self.n_inputs
        guess = np.full(n, self.u_ref) if u0 is None else np.asarray(u0, dtype=float).ravel()
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        return self.model.solve(self._parameters(state, structure), guess, np.zeros(3 * n), np.zeros(n))

    def with_settings(self, **changes) -> PlantMPCAgent:
        """A new agent for the same env and plant model with some settings changed."""
        return PlantMPCAgent(self._env, replace(self.settings, **changes), self._plant)
