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

The prediction is :func:`omr_gym.dynamics.evaluate_law` and :func:`omr_gym.dynamics.advance`
with the plant model's :class:`~omr_gym.dynamics.Drive`, evaluated on CasADi symbols and
unrolled by :func:`agents.mpc_model.horizon_expressions`: the functions the env runs on floats (one
source of truth).  It applies no saturation: the wheel constraint
keeps the commanded wheels u_k g(z_k) within the limit the agent believes in, for the
inputs it chooses (k = d..N-1); the commands in flight were chosen under the same limit for
the predicted state.

A model equal to the nominal robot (no delay, no lag, traction 1, the nominal q_max and L_w)
takes :class:`agents.mpc.MPCAgent`'s own model and code path: the agent is then MPC15 bit for
bit.  The agent never reads ``info["truth"]``: the model is given, by :meth:`set_plant` (the
oracle wrapper ``agents.oracle`` hands it the episode's true plant) or the constructor (the
deployable robust variant, :func:`robust_plant`).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np

from agents.mpc import MPCAgent, read_state
from agents.mpc_model import NOMINAL, Structure, problem_for_env
from agents.mpc_settings import MPCSettings
from agents.sqp import MPCSolver
from omr_gym.backend import MATH
from omr_gym.control_law import max_feasible_speed
from omr_gym.dynamics import Drive, State, advance, evaluate_law
from omr_gym.guard import guard_speed
from omr_gym.perturbation import PRESETS, Perturbation, PerturbationPreset, lag_factors
from omr_gym.robot import RobotParams
from omr_gym.saturation import saturation_function
from omr_gym.validation import non_negative_float, non_negative_int, positive_float

__all__ = ["ROBUST_MARGINS", "PlantMPCAgent", "PlantModel", "robust_margin", "robust_plant"]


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
        set_ = object.__setattr__  # frozen: the checked values replace the given ones once
        set_(self, "delay_steps", non_negative_int("PlantModel.delay_steps (steps)", self.delay_steps))
        set_(
            self,
            "motor_time_constant",
            non_negative_float("PlantModel.motor_time_constant (s)", self.motor_time_constant),
        )
        try:
            traction = np.asarray(self.traction, dtype=object).ravel()
        except (TypeError, ValueError):
            traction = np.zeros(0)
        if traction.shape != (3,):
            raise ValueError(f"PlantModel.traction must be three positive finite factors, got {self.traction!r}")
        c1, c2, c3 = (positive_float("PlantModel.traction", c) for c in traction)
        set_(self, "traction", (c1, c2, c3))
        for name, unit in (("q_max", "m/s"), ("wheel_distance", "m")):
            value = getattr(self, name)
            if value is not None:
                set_(self, name, positive_float(f"PlantModel.{name} ({unit}; or None)", value))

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
        self._plant_models: dict[tuple[int, Structure | None], tuple[Any, MPCSolver]] = {}
        self._model_key: tuple[int, Structure | None] | None = None
        cfg = env.unwrapped.config
        self._saturation = saturation_function(cfg.saturation, cfg.robot, cfg.priority_share)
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

    def _shape(self, plant: PlantModel, dt: float) -> Structure | None:
        """The NLP's shape, None for the nominal model (then :class:`MPCAgent`'s own NLP)."""
        if plant.is_nominal(self._robot):
            return None
        lag = lag_factors(Perturbation(motor_time_constant=plant.motor_time_constant), dt)
        return Structure(plant.delay_steps, lag, plant=True)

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
        self._before: tuple[np.ndarray, tuple[float, float, float], tuple[float, ...]] | None = None

    def _use_path(self, path) -> MPCSolver:
        structure = self._structure
        key = (id(path), structure)
        if path is self._path and self._model is not None and self._model_key == key:
            return self._model
        entry = self._plant_models.get(key)
        if entry is None or entry[0] is not path:
            problem = problem_for_env(self._env, self.settings, path)
            model = MPCSolver(problem, self.settings, NOMINAL if structure is None else structure)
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

    def _parameters(self, state: np.ndarray, structure: Structure) -> np.ndarray:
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

    def _drive(self, structure: Structure) -> Drive:
        robot = self._robot
        ratio = self._plant.limit(robot) / robot.q_max
        return Drive(self._motor, structure.lag, ratio, self._plant.traction, self._plant.distance(robot))

    def _feasible_when_acting(self, state: np.ndarray, structure: Structure) -> float:
        """The largest u_R within the believed limit at the state where the next command acts.

        The commands in flight are rolled on floats through the same model as the horizon
        (no saturation), so this is the prediction's z_d.
        """
        cfg, path = self._env.config, self._current_path
        z = State(*(float(v) for v in state))
        drive = self._drive(structure)
        for u_act in self._queue:
            ev = evaluate_law(z, path, cfg, MATH)
            moved = advance(z, u_act, ev.law, cfg, None, drive, MATH)
            z = State(moved.x, moved.y, moved.theta, moved.s)
            drive = drive._replace(motor=moved.motor)
        ev = evaluate_law(z, path, cfg, MATH)
        return float(max_feasible_speed(ev.law, self._plant.limit(self._robot), MATH))

    def _after_sending(self, state: np.ndarray, u: float, structure: Structure) -> None:
        """Track the motors (the env's update at the measured state) and the queue."""
        u_act = self._queue[0] if self._queue else u
        if structure.lag is not None:
            cfg, path = self._env.config, self._current_path
            z = State(*(float(v) for v in state))
            ev = evaluate_law(z, path, cfg, MATH)
            moved = advance(z, u_act, ev.law, cfg, self._saturation, self._drive(structure), MATH)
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
        self._before = (state, self._motor, tuple(self._queue))
        self._after_sending(state, u, structure)
        return u

    def record_sent(self, u: float) -> None:
        """The robot was sent ``u`` (m/s) at this step instead of the agent's own choice.

        For an agent that labels while another drives (DAgger's learner, a noisy
        demonstration): the queue of commands in flight and the motor estimate are tracked
        again from the command really sent, so that the next steps plan from the commands
        really in flight.  Call it after :meth:`act`, before the next one; without a delay
        and a lag (the nominal model) there is nothing to track.
        """
        before, self._before = self._before, None
        if self._structure is None or before is None:
            return
        state, motor, queue = before
        self._motor, self._queue = motor, deque(queue)
        self._after_sending(state, float(u), self._structure)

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
