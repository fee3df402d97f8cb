"""The wheel-limit guard: a safety filter on the forward velocity u_R.

Every wheel speed the law commands is u_R times a function of the state (Eq. 4 and 9), so
the largest u_R that keeps every commanded wheel within q_max has a closed form,
``info["max_feasible_speed"]`` (:func:`omr_gym.control_law.max_feasible_speed`).  The guard
is ``u_R = min(u_R, (1 - GUARD_MARGIN) * max_feasible_speed)``, written once here and used

- by agents, through :class:`GuardedAgent` (the MPC and the trained policies apply it as
  their last step),
- by any RL library, through the Gymnasium wrapper :class:`WheelLimitGuard` around the env
  (and :class:`omr_gym.sb3.SB3WheelLimitGuard` around the SB3 adapter of the batched env),
- as an action space that cannot leave the limit: :class:`FeasibleSpeedAction` maps an
  action in [-1, 1] onto [0, (1 - GUARD_MARGIN) * max_feasible_speed] (:func:`feasible_speed`),
  so "at the limit" is the action 1 in every state, and :class:`FeasibleSpeedAgent` acts so
  with a policy trained behind it.

What it guarantees: the wheel speeds *commanded at the sampling instant* stay within
q_max, also after the action is cast to float32 (the action space's dtype, which every RL
library casts to): ``GUARD_MARGIN`` = 1e-6 is about eight float32 ulps, more than the
rounding of a cast, and far below anything that changes the cost (1e-6 relative in u_R).
Because the law is held over each step (zero-order hold, :mod:`omr_gym.dynamics`), the
commanded wheels are constant over the step, so the limit holds over the whole step.

What it does not guarantee: that the robot stays on the path (a slower u_R is not always a
better one), that the *next* state is feasible at the same speed, or anything about a
plant that differs from the model (a delayed or noisy robot sees other wheel speeds).  It
never raises the speed: it is a filter, not a controller.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from omr_gym.backend import MATH, NUMPY, Namespace
from omr_gym.config import EnvConfig
from omr_gym.control_law import max_feasible_speed
from omr_gym.controller import Controller
from omr_gym.dynamics import Drive, State, advance, evaluate_law
from omr_gym.observation import action_from_speed, speed_from_action
from omr_gym.perturbation import lag_factors
from omr_gym.validation import finite_float, non_negative_float, positive_float

__all__ = [
    "GUARD_MARGIN",
    "FeasibleSpeedAction",
    "FeasibleSpeedAgent",
    "GuardedAgent",
    "PlantGuard",
    "PlantGuardedAgent",
    "PlantWheelLimitGuard",
    "WheelLimitGuard",
    "feasible_speed",
    "guard_speed",
]

#: Relative margin inside the closed-form limit: about 8 float32 ulps (2**-23 ~ 1.2e-7 each).
GUARD_MARGIN = 1e-6


def guard_speed(u_R: Any, max_feasible_speed: Any, xp: Namespace = NUMPY, margin: float = GUARD_MARGIN) -> Any:
    """u_R limited to ``(1 - margin) * max_feasible_speed`` (m/s), element-wise.

    Works on floats (``xp=MATH``) and NumPy arrays (the batched env's actions).  A NaN
    limit (never produced by the env) leaves u_R unchanged.  ``margin=0`` is the exact
    closed-form limit, safe only for actions passed as float64.
    """
    limit = (1.0 - margin) * max_feasible_speed
    if xp.name == "math":
        return u_R if not limit < u_R else limit
    return np.where(limit < u_R, limit, u_R)


class GuardedAgent:
    """An agent whose every u_R passes through :func:`guard_speed` (see the module docstring).

    ``GuardedAgent(agent).act(obs, info)`` reads ``info["max_feasible_speed"]``, the limit at
    the state the env returned with ``obs``.  ``margin`` is the relative margin inside it
    (default ``GUARD_MARGIN``; 0 for the exact limit with float64 actions).  Statistics and
    other attributes of the wrapped agent stay reachable (``stats()``, ``horizon``, ...).
    """

    def __init__(self, agent: Controller, margin: float = GUARD_MARGIN) -> None:
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
        self.agent = agent
        self.margin = float(margin)

    def reset(self) -> None:
        """Reset the wrapped agent."""
        self.agent.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The wrapped agent's u_R in m/s, limited by the guard."""
        u = float(self.agent.act(observation, info))
        limit = float(info["max_feasible_speed"])
        return float(guard_speed(u, limit, MATH, self.margin)) if math.isfinite(limit) else u

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["agent"], name)


class _LimitReader(gym.Wrapper):
    """A wrapper of ``OMRPathFollow-v0`` that keeps the largest feasible speed the env returned last."""

    def __init__(self, env: gym.Env) -> None:
        if not isinstance(getattr(env.unwrapped, "config", None), EnvConfig):
            raise ValueError(f"{type(self).__name__} wraps OMRPathFollow-v0 (it reads its info), got {env.unwrapped!r}")
        super().__init__(env)
        self._limit = math.inf

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and remember the largest feasible speed at the start."""
        obs, info = self.env.reset(**kwargs)
        self._limit = float(info["max_feasible_speed"])
        return obs, info

    @staticmethod
    def _scalar(action: Any) -> float | None:
        """The action as a float, or None for anything else (NaN, wrong shape): the env refuses those."""
        a = np.asarray(action)
        return float(a.reshape(())) if a.size == 1 and a.dtype.kind == "f" and np.all(np.isfinite(a)) else None

    def _step_env(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env and remember the largest feasible speed at the new state."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._limit = float(info["max_feasible_speed"])
        return obs, reward, terminated, truncated, info


class WheelLimitGuard(_LimitReader, gym.utils.RecordConstructorArgs):
    """A Gymnasium wrapper that applies :func:`guard_speed` to every action of the env.

    The action is first clipped to the action space (as the env does), then limited by the
    largest feasible speed at the current state, read from the ``info`` the env returned
    last.  The wrapped env's ``info`` is unchanged; ``info["action"]`` is the u_R actually
    applied.  Use it to train or act with any RL library so that no commanded wheel exceeds
    q_max (module docstring: what it guarantees and what it does not).

    With ``penalty`` w > 0 (for training), the reward also pays for what the guard removed:
    minus w (max_i |q_i| - q_max), q the wheel speeds (m/s) the *unguarded* u_R would have
    commanded at the state (a fixed Lagrange multiplier on the per-step constraint cost);
    the wheels scale with u_R, so the excess is q_max (u_R / limit - 1) for u_R over the
    limit, and 0 otherwise.  Without it a policy behind the guard is indifferent to how far
    over the limit it commands (PPO's raw commands then exceed the limit on most steps); with
    it they stay close to the limit (docs/baselines.md, "Within the wheel limit").
    ``info["guard_excess"]`` is that excess in m/s (0 at or below the limit).

    Args:
        env: An ``OMRPathFollow-v0`` env (possibly wrapped).
        penalty: The weight w (per m/s; 0: the env's reward unchanged).

    Raises:
        ValueError: ``env`` is not ``OMRPathFollow-v0``, or ``penalty`` is negative or not finite.
    """

    def __init__(self, env: gym.Env, penalty: float = 0.0) -> None:
        self.penalty = non_negative_float("penalty", penalty)
        # The spec records the penalty, so that gym.make(env.spec) rebuilds the guarded env.
        gym.utils.RecordConstructorArgs.__init__(self, penalty=self.penalty)
        super().__init__(env)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the guarded action."""
        a = self._scalar(action)
        excess = 0.0
        if a is not None:
            cfg = self.env.unwrapped.config  # type: ignore[attr-defined]
            low, high = self.action_space.low.item(), self.action_space.high.item()  # type: ignore[attr-defined]
            u = speed_from_action(cfg, min(max(a, low), high))
            action = np.array([action_from_speed(cfg, guard_speed(u, self._limit, MATH))], dtype=np.float32)
            if u > self._limit > 0.0:  # the peak wheel is q_max at the limit and scales with u_R
                excess = cfg.robot.q_max * (u / self._limit - 1.0)
        obs, reward, terminated, truncated, info = self._step_env(action)
        info["guard_excess"] = excess
        if self.penalty:
            reward = float(reward) - self.penalty * excess
        return obs, reward, terminated, truncated, info


# --------------------------------------------------------------------------------------
# The action relative to the largest feasible speed
# --------------------------------------------------------------------------------------


FEASIBLE_CENTRES = ("half", "reference")
"""What the action 0 of :func:`feasible_speed` is: half the feasible speed, or u_ref."""


def feasible_speed(action: float, max_feasible_speed: float, u_max: float, u_ref: float | None = None) -> float:
    """u_R (m/s) for an action in [-1, 1] relative to the largest feasible speed.

    Without ``u_ref``: ``0.5 (a + 1) top`` with a clipped to [-1, 1] and ``top = (1 -
    GUARD_MARGIN) max_feasible_speed``: -1 is a standstill, 0 half the limit and 1 the guard's
    limit (:func:`guard_speed`).  With ``u_ref``, the action 0 is ``mid = min(u_ref, top)``
    (u_ref, or the limit where that is lower): [-1, 0] maps linearly onto [0, mid] and [0, 1]
    onto [mid, top], so an untrained Gaussian policy (mean ~0) drives at u_ref within the
    limit, as on the env's unit scale.  An infinite limit (no wheel turns with u_R) reads as
    ``u_max``; where the limit exceeds u_max the env's own clip at u_max applies, which is
    within the limit too.
    """
    a = min(max(action, -1.0), 1.0)
    top = (1.0 - GUARD_MARGIN) * max_feasible_speed if math.isfinite(max_feasible_speed) else u_max
    if u_ref is None:
        return 0.5 * (a + 1.0) * top
    mid = min(u_ref, top)
    return (a + 1.0) * mid if a <= 0.0 else mid + a * (top - mid)


def _reference_of(centre: str, u_ref: float) -> float | None:
    """:func:`feasible_speed`'s ``u_ref`` for a ``centre``: u_ref for ``"reference"``, None for ``"half"``."""
    if centre not in FEASIBLE_CENTRES:
        raise ValueError(f"centre must be one of {', '.join(FEASIBLE_CENTRES)}, got {centre!r}")
    return u_ref if centre == "reference" else None


class FeasibleSpeedAction(_LimitReader, gym.utils.RecordConstructorArgs):
    """A Gymnasium wrapper whose action is u_R relative to the largest feasible speed (:func:`feasible_speed`).

    The action space is ``Box(-1, 1, (1,), float32)`` whatever the env's action scale: -1 is a
    standstill and 1 the wheel limit at the current state (``info["max_feasible_speed"]``, as
    :class:`WheelLimitGuard` reads it), so no action commands a wheel over q_max and the
    policy need not track a limit that changes from state to state (behind
    :class:`WheelLimitGuard` every action above the limit has the same effect, a plateau on
    which a policy gradient has no slope).  ``info["action"]`` is the u_R applied (m/s).
    A NaN or wrongly shaped action goes through to the env, which refuses it.
    Evaluate a policy trained behind it with :class:`FeasibleSpeedAgent`.

    Args:
        env: An ``OMRPathFollow-v0`` env (possibly wrapped).
        centre: What the action 0 is: ``"half"`` the feasible speed, or ``"reference"``: the
            env's u_ref (the limit where that is lower), :func:`feasible_speed`.

    Raises:
        ValueError: ``env`` is not ``OMRPathFollow-v0``, or ``centre`` is not one of
            :data:`FEASIBLE_CENTRES`.
    """

    def __init__(self, env: gym.Env, centre: str = "half") -> None:
        self.centre = centre
        gym.utils.RecordConstructorArgs.__init__(self, centre=centre)
        super().__init__(env)
        self._u_ref = _reference_of(centre, self.env.unwrapped.config.u_ref)  # type: ignore[attr-defined]
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with u_R = :func:`feasible_speed` of the action."""
        a = self._scalar(action)
        if a is not None:
            cfg = self.env.unwrapped.config  # type: ignore[attr-defined]
            u = feasible_speed(a, self._limit, cfg.u_max, self._u_ref)
            action = np.array([action_from_speed(cfg, u)], dtype=np.float32)
        return self._step_env(action)


class FeasibleSpeedAgent:
    """An agent for a policy trained behind :class:`FeasibleSpeedAction`.

    The wrapped agent (a :class:`agents.policy.PolicyAgent` of such a model, which reads its
    action a in [-1, 1] as the env's unit scale, u = (a + 1) u_max / 2) has its u_R mapped
    back to a and then onto the feasible speed: ``feasible_speed(2 u / u_max - 1, limit)``
    with the limit ``info["max_feasible_speed"]`` at the state the env returned.  Statistics
    and other attributes of the wrapped agent stay reachable.

    Args:
        agent: The agent whose act() is the policy's unit-scale speed.
        u_max: The u_max of that unit scale, m/s (default the env's default, 0.4).
        centre: The training wrapper's ``centre`` (:class:`FeasibleSpeedAction`).
        u_ref: The u_ref of the env the policy was trained on, m/s (read with ``centre``
            ``"reference"`` only; default the env's default, 0.2).

    Raises:
        ValueError: ``u_max`` or ``u_ref`` is not positive, or ``centre`` is unknown.
    """

    def __init__(
        self, agent: Controller, u_max: float = 0.4, centre: str = "half", u_ref: float = EnvConfig.u_ref
    ) -> None:
        self.agent = agent
        self.u_max = positive_float("u_max", u_max)
        self.u_ref = positive_float("u_ref", u_ref)
        self.centre = centre
        self._u_ref = _reference_of(centre, self.u_ref)

    def reset(self) -> None:
        """Reset the wrapped agent."""
        self.agent.reset()

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """u_R in m/s: the wrapped agent's action read relative to the feasible speed."""
        a = 2.0 * float(self.agent.act(observation, info)) / self.u_max - 1.0
        return feasible_speed(a, float(info["max_feasible_speed"]), self.u_max, self._u_ref)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["agent"], name)


# --------------------------------------------------------------------------------------
# The guard for a perturbed robot
# --------------------------------------------------------------------------------------


class PlantGuard:
    """The wheel-limit guard for a robot with an actuation delay, a motor lag and a sagging battery.

    What it knows is the robot's specification, the design constants a controller on the
    robot has (``env.unwrapped.config.plant``: the delay d in steps, the motor time constant
    tau, the battery's sag range; :func:`omr_gym.history.design_values`), and what the robot
    measures (``info``'s pose and s) -- never ``info["truth"]``.  At each step it bounds the
    u_R to send by the largest speed that keeps every commanded wheel within the **worst-case
    true limit** (1 - battery_sag) q_max, times (1 - ``margin``), **at the state where that u_R
    will act**: it rolls the d commands in flight through the nominal model with the motor
    lag (:func:`omr_gym.dynamics.advance`, the env's own step), from its estimate of the
    motors, which it tracks from what it sent (the env's motor update: exact while the wheels
    are within the limit, which the guard keeps).

    What it guarantees: on a robot whose only imperfections are the delay, the motor lag and
    the battery sag (any true limit in the sag range), no commanded wheel ever exceeds the
    true limit, whatever the actions asked for (tests/test_plant_guard.py drives adversarial
    action sequences): the prediction is then exact, and the commands in flight were guarded
    in turn.  With d = 0 it also holds under pose noise (the u_R acts at once, at the state
    the guard sees).  The float32 cast of the action is accounted for (:func:`float32_below`).

    What it does not guarantee: under pose noise with a delay, wheel slip or a wrong wheel
    distance the predicted state differs from the one where the command acts, so the bound
    is approximate; ``margin`` buys room for that (docs/robustness.md measures the violations
    that remain on the presets).  It does not keep the robot on the path, and it never raises
    a speed: it is a filter.

    Args:
        config: the env's configuration (``env.unwrapped.config``).
        margin: the relative margin inside the worst-case true limit, in [0, 1).
    """

    def __init__(self, config: EnvConfig, margin: float = 0.0) -> None:
        if not isinstance(config, EnvConfig):
            raise ValueError(f"PlantGuard needs the env's EnvConfig (env.unwrapped.config), got {config!r}")
        margin = finite_float("margin", margin)
        if not 0.0 <= margin < 1.0:
            raise ValueError(f"margin must lie in [0, 1), got {margin!r}")
        plant = config.plant
        self.config, self.margin = config, margin
        self.delay = plant.delay_steps
        #: The limit the commanded wheels are kept within, m/s: the battery's worst case, less the margin.
        self.limit = (1.0 - plant.battery_sag) * config.robot.q_max * (1.0 - margin)
        self._lag = lag_factors(plant, config.dt)
        self.reset()

    def reset(self) -> None:
        """A new episode: nothing in flight, the motors at rest."""
        self._queue: deque[float] = deque([0.0] * self.delay)
        self._motor: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def _drive(self) -> Drive:
        """The nominal robot's wheels with the known lag, from the motor estimate."""
        return Drive(self._motor, self._lag, 1.0, (1.0, 1.0, 1.0), self.config.robot.wheel_distance)

    def speed_limit(self, info: dict[str, Any], path: Any) -> float:
        """The largest u_R in m/s that keeps the wheels within :attr:`limit` where it will act.

        Args:
            info: the env's info at this step (``pose``, ``s``).
            path: the episode's path (``info["path"]`` at reset).
        """
        cfg = self.config
        z = _state_of(info)
        if not self._queue:  # it acts now, at the state the robot measured
            return float(max_feasible_speed(evaluate_law(z, path, cfg, MATH).law, self.limit))
        drive = self._drive()
        for u_act in self._queue:  # the commands in flight act first
            law = evaluate_law(z, path, cfg, MATH).law
            moved = advance(z, u_act, law, cfg, None, drive, MATH)
            z = State(float(moved.x), float(moved.y), float(moved.theta), float(moved.s))
            drive = drive._replace(motor=moved.motor)
        return float(max_feasible_speed(evaluate_law(z, path, cfg, MATH).law, self.limit))

    def sent(self, u_R: float, info: dict[str, Any], path: Any) -> None:
        """Record the u_R sent at this step (after the guard): the queue and the motors' estimate."""
        u_act = self._queue[0] if self._queue else u_R
        if self._lag is not None:
            cfg = self.config
            law = evaluate_law(_state_of(info), path, cfg, MATH).law
            moved = advance(_state_of(info), u_act, law, cfg, None, self._drive(), MATH)
            m1, m2, m3 = moved.motor
            self._motor = (float(m1), float(m2), float(m3))
        if self._queue:
            self._queue.append(u_R)
            self._queue.popleft()

    def guard(self, u_R: float, info: dict[str, Any], path: Any) -> float:
        """``u_R`` (m/s) limited by :meth:`speed_limit`, recorded as sent."""
        limit = self.speed_limit(info, path)
        u = u_R if not limit < u_R else limit
        self.sent(u, info, path)
        return u


def _state_of(info: dict[str, Any]) -> State:
    """The measured (x, y, theta, s) of an info, as floats."""
    x, y, theta = (float(v) for v in info["pose"])
    return State(x, y, theta, float(info["s"]))


def float32_below(u_R: float, limit: float, config: EnvConfig) -> np.ndarray:
    """The env's float32 action for u_R (m/s), stepped down until the u_R it maps to is at most ``limit``.

    Libraries send float32 actions; the cast can raise u_R by an ulp, which would cross an
    exact limit.  Returns the (1,) float32 action.
    """
    action = np.array([action_from_speed(config, u_R)], dtype=np.float32)
    while float(speed_from_action(config, float(action[0]))) > limit and math.isfinite(float(action[0])):
        action = np.nextafter(action, np.float32(-np.inf), dtype=np.float32)
    return action


class PlantGuardedAgent:
    """An agent whose every u_R passes through a :class:`PlantGuard` (the perturbed robot's guard).

    Args:
        agent: the controller to guard.
        config: the env's configuration (``env.unwrapped.config``).
        margin: as :class:`PlantGuard`.
    """

    def __init__(self, agent: Controller, config: EnvConfig, margin: float = 0.0) -> None:
        self.agent = agent
        self.plant_guard = PlantGuard(config, margin)
        self._path: Any = None

    def reset(self) -> None:
        """Reset the wrapped agent and the guard."""
        self.agent.reset()
        self.plant_guard.reset()
        self._path = None

    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """The wrapped agent's u_R in m/s, limited by the guard."""
        self._path = info.get("path", self._path)
        if self._path is None:
            raise ValueError("PlantGuardedAgent needs info['path'] at reset (the info of OMRPathFollow-v0)")
        u = float(self.agent.act(observation, info))
        return self.plant_guard.guard(u, info, self._path)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.__dict__["agent"], name)


class PlantWheelLimitGuard(gym.Wrapper, gym.utils.RecordConstructorArgs):
    """A Gymnasium wrapper that passes every action through a :class:`PlantGuard`.

    The action is clipped to the action space, mapped to u_R, limited by the guard and sent
    as the float32 action whose u_R is within the limit (:func:`float32_below`).  Reward and
    info are the env's; ``info["action"]`` is the u_R applied.  Use it to train or act with
    any RL library on a perturbed robot (the class docstring of :class:`PlantGuard`: what it
    guarantees and what it does not).

    Args:
        env: an ``OMRPathFollow-v0`` env (possibly wrapped; its own action space).
        margin: as :class:`PlantGuard`.
    """

    def __init__(self, env: gym.Env, margin: float = 0.0) -> None:
        config = getattr(env.unwrapped, "config", None)
        if not isinstance(config, EnvConfig):
            raise ValueError(f"PlantWheelLimitGuard guards OMRPathFollow-v0, got {env.unwrapped!r}")
        gym.utils.RecordConstructorArgs.__init__(self, margin=margin)
        super().__init__(env)
        self.plant_guard = PlantGuard(config, margin)
        self._info: dict[str, Any] = {}
        self._path: Any = None

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        """Reset the env and the guard."""
        obs, info = self.env.reset(**kwargs)
        self.plant_guard.reset()
        self._info, self._path = info, info["path"]
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        """Step the env with the guarded action."""
        a = np.asarray(action)
        if a.size == 1 and a.dtype.kind == "f" and np.all(np.isfinite(a)):
            cfg = self.plant_guard.config
            low, high = self.action_space.low.item(), self.action_space.high.item()  # type: ignore[attr-defined]
            u = float(speed_from_action(cfg, min(max(float(a.reshape(())), low), high)))
            limit = self.plant_guard.speed_limit(self._info, self._path)
            action = float32_below(min(u, limit), limit, cfg)
            self.plant_guard.sent(float(speed_from_action(cfg, float(action[0]))), self._info, self._path)
        # Anything else (NaN, wrong shape) goes through unchanged: the env refuses it.
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._info = info
        return obs, reward, terminated, truncated, info
