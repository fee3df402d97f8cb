"""Physical perturbations of the robot: settings, presets and the perturbed plant step.

The nominal env is the paper's idealised robot: it does what the law commands, at once,
with the wheels and geometry the law assumes, and its pose is known exactly.  A
:class:`Perturbation` makes the simulated robot (the *plant*) differ from that model in
the ways small omnidirectional robots do, while the law (Eq. 9) keeps running on the robot
with the nominal model (docs/robustness.md has the equations, the presets and their sources):

- actuation delay: the u_R chosen at step k acts from step k + d;
- wheel motor dynamics: applied wheel speeds follow the saturated command through a
  first-order lag with time constant tau;
- traction: each wheel's ground speed is its speed times a factor in [1 - slip, 1];
- battery: the true wheel limit lies in [(1 - sag) q_max, q_max];
- geometry: the true wheel distance is L_w (1 + e), |e| <= geometry_error;
- sensing: Gaussian noise on the measured pose.

What is drawn when (from the env's generator, after the start state, so that a seed gives
the same start under every preset): at each reset five uniforms u in [0, 1) (traction of
wheels 1-3, battery, geometry) and a block of :data:`NOISE_BLOCK` x 3 standard normals;
a new block whenever one is used up.  The nominal settings draw nothing.

The plant's step itself is :func:`omr_gym.dynamics.advance` with the robot's
:class:`~omr_gym.dynamics.Drive` (the nominal robot is its identity case); what a perturbed
robot keeps between steps (the episode's draws, the commands in flight, the pose noise) is
:class:`PlantState`, which both envs use (the single env as N = 1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

import numpy as np

from omr_gym.backend import Value
from omr_gym.choices import Choice
from omr_gym.dynamics import Drive
from omr_gym.robot import RobotParams
from omr_gym.validation import RANGES, as_dataclass, in_range

__all__ = [
    "MAX_DELAY_STEPS",
    "NOISE_BLOCK",
    "PRESETS",
    "EpisodeDraw",
    "Perturbation",
    "PerturbationPreset",
    "PlantState",
    "draw_episode",
    "lag_factors",
    "make_perturbation",
    "measure",
]

#: Rows of pose noise drawn at once (per reset and whenever used up): 64 steps, 3.2 s.
NOISE_BLOCK = 64
#: Largest actuation delay accepted, in steps (1 s at the paper's 0.05 s).
MAX_DELAY_STEPS = int(RANGES["perturbation.delay_steps"].high)


@dataclass(frozen=True)
class Perturbation:
    """How the simulated robot differs from the model the law uses; all zero: the paper's robot.

    Attributes:
        delay_steps: d, whole sampling periods between choosing u_R and its acting
            (0 to :data:`MAX_DELAY_STEPS`).  The commands in flight at reset are 0 m/s:
            the robot starts at rest and stands still for its first d steps.
        motor_time_constant: tau in s of the first-order lag from the saturated command
            to the wheel speed (0: the wheels follow at once).
        slip: each wheel's traction factor is drawn per episode in [1 - slip, 1], in [0, 1).
        battery_sag: the true wheel limit is drawn per episode in
            [(1 - battery_sag) q_max, q_max], battery_sag in [0, 1).
        geometry_error: the true wheel distance is L_w (1 + e) with e drawn per episode
            in [-geometry_error, geometry_error], in [0, 0.5].
        position_noise: standard deviation in m of the measured x and y, in [0, 10].
        heading_noise: standard deviation in rad of the measured theta, in [0, pi] (beyond,
            the wrapped theta_e measured is uniform noise).

    The ranges (:data:`omr_gym.validation.RANGES`, docs/environment.md, "Ranges") also bound
    motor_time_constant, tau in [0, 10] s: with dt >= 1e-6 s, dt / tau >= 1e-7 and the
    lag's factors keep nine digits.
    """

    delay_steps: int = 0
    motor_time_constant: float = 0.0
    slip: float = 0.0
    battery_sag: float = 0.0
    geometry_error: float = 0.0
    position_noise: float = 0.0
    heading_noise: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            object.__setattr__(
                self, f.name, in_range(f"Perturbation.{f.name}", getattr(self, f.name), f"perturbation.{f.name}")
            )

    @property
    def nominal(self) -> bool:
        """Whether nothing is perturbed (the env is then exactly the paper's)."""
        return all(getattr(self, f.name) == 0 for f in fields(self))

    def scaled(self, scale: float) -> Perturbation:
        """Every range times ``scale`` (>= 0); the delay rounds half up to whole steps.

        Raises:
            ValueError: ``scale`` is negative or not a number, or a scaled range leaves its
                interval (e.g. slip 0.6 at scale 2).
        """
        k = in_range("perturbation_scale", scale)
        if k == 1.0:
            return self
        values: dict[str, Any] = {f.name: getattr(self, f.name) * k for f in fields(self)}
        values["delay_steps"] = math.floor(self.delay_steps * k + 0.5)
        try:
            return replace(self, **values)
        except ValueError as error:
            raise ValueError(f"perturbation_scale {k:g}: {error}") from None


class PerturbationPreset(Choice):
    """Named settings (docs/robustness.md, "Presets", has the sources of each range)."""

    NOMINAL = "nominal"
    MILD = "mild"
    REALISTIC = "realistic"
    HARSH = "harsh"


PerturbationPreset._label = "perturbation"  # type: ignore[attr-defined]


#: The presets for the paper's robot (L_w = 0.2 m, q_max = 0.3 m/s, Delta = 0.05 s).
PRESETS: dict[PerturbationPreset, Perturbation] = {
    PerturbationPreset.NOMINAL: Perturbation(),
    PerturbationPreset.MILD: Perturbation(
        delay_steps=0,
        motor_time_constant=0.02,
        slip=0.04,
        battery_sag=0.05,
        geometry_error=0.01,
        position_noise=0.002,
        heading_noise=0.005,
    ),
    PerturbationPreset.REALISTIC: Perturbation(
        delay_steps=1,
        motor_time_constant=0.05,
        slip=0.1,
        battery_sag=0.12,
        geometry_error=0.02,
        position_noise=0.01,
        heading_noise=0.0175,
    ),
    PerturbationPreset.HARSH: Perturbation(
        delay_steps=2,
        motor_time_constant=0.1,
        slip=0.2,
        battery_sag=0.21,
        geometry_error=0.05,
        position_noise=0.03,
        heading_noise=0.05,
    ),
}


def make_perturbation(value: Any) -> Perturbation:
    """The settings for the env option ``perturbation=``.

    Args:
        value: a preset name (``"nominal"``, ``"mild"``, ``"realistic"``, ``"harsh"``), a
            :class:`PerturbationPreset`, a :class:`Perturbation`, a dict of its fields, or
            None (nominal).

    Raises:
        ValueError: an unknown name (the message lists the valid choices), an unknown
            field or a value out of range.
    """
    if isinstance(value, PerturbationPreset | str):
        return PRESETS[PerturbationPreset.parse(value)]
    if value is None or isinstance(value, Perturbation | dict):
        return as_dataclass(Perturbation, value, "perturbation")
    raise ValueError(f"perturbation must be a preset name, a Perturbation or a dict of its fields, got {value!r}")


class EpisodeDraw(NamedTuple):
    """What the plant draws at reset: fixed for the episode.

    Attributes:
        traction: the three wheels' traction factors, each in [1 - slip, 1].
        limit_ratio: true q_max / nominal q_max, in [1 - battery_sag, 1].
        wheel_distance: the true L_w in m.
    """

    traction: tuple[float, float, float]
    limit_ratio: float
    wheel_distance: float


def draw_episode(settings: Perturbation, robot: RobotParams, rng: np.random.Generator) -> EpisodeDraw:
    """Five uniforms from ``rng`` mapped onto the episode's plant (always five: common random numbers).

    The same seed gives the same uniforms under any non-nominal settings, so a sweep over
    ``perturbation_scale`` perturbs the same episodes more or less, monotonically.
    """
    u = rng.random(5)
    t1, t2, t3 = (1.0 - settings.slip * float(u[i]) for i in range(3))
    ratio = 1.0 - settings.battery_sag * float(u[3])
    distance = robot.wheel_distance * (1.0 + settings.geometry_error * (2.0 * float(u[4]) - 1.0))
    return EpisodeDraw((t1, t2, t3), ratio, distance)


def measure(x: Value, y: Value, theta: Value, noise: Any, settings: Perturbation) -> tuple[Value, Value, Value]:
    """The measured pose: the true one plus the deviations times ``noise``.

    ``noise`` holds three standard normals (or three (N,) arrays of them) for x, y, theta.
    """
    sp, sh = settings.position_noise, settings.heading_noise
    return x + sp * noise[0], y + sp * noise[1], theta + sh * noise[2]


def lag_factors(settings: Perturbation, dt: float) -> tuple[float, float] | None:
    """(a, b) = (exp(-Delta / tau), (1 - a) tau / Delta) for the motor lag; None when tau = 0."""
    tau = settings.motor_time_constant
    if tau == 0.0:
        return None
    a = math.exp(-dt / tau)
    return a, (1.0 - a) * tau / dt


class PlantState:
    """What N perturbed robots keep between steps: the episode's draws, the commands in flight, the pose noise.

    Both envs hold one (the single env with N = 1); the motors' state is part of the envs'
    :class:`~omr_gym.dynamics.Drive`, like the pose.

    Args:
        settings: the perturbation in effect (``EnvConfig.plant``), not nominal.
        robot: the nominal robot.
        dt: the sampling period in s.
        n: the number of sub-envs.

    Attributes:
        in_flight: (N, d) the commands chosen and not yet acting, m/s, the next to act first.
        traction: (3, N) each wheel's traction factor of the episode.
        limit_ratio: (N,) true q_max / nominal q_max of the episode.
        wheel_distance: (N,) the true L_w of the episode, m.
        lag: the motor lag's factors (:func:`lag_factors`), or None.
    """

    def __init__(self, settings: Perturbation, robot: RobotParams, dt: float, n: int) -> None:
        self.settings, self.robot = settings, robot
        self.lag = lag_factors(settings, dt)
        self.in_flight = np.zeros((n, settings.delay_steps))
        self.traction = np.ones((3, n))
        self.limit_ratio = np.ones(n)
        self.wheel_distance = np.full(n, robot.wheel_distance)
        self._noise = np.zeros((n, NOISE_BLOCK, 3))
        self._noise_at = np.zeros(n, dtype=np.int64)

    def reset(self, i: int, rng: np.random.Generator) -> None:
        """Sub-env i's robot for a new episode: five uniforms, then a block of noise, from ``rng``; at rest."""
        draw = draw_episode(self.settings, self.robot, rng)
        self.traction[:, i] = draw.traction
        self.limit_ratio[i], self.wheel_distance[i] = draw.limit_ratio, draw.wheel_distance
        self._noise[i] = rng.standard_normal((NOISE_BLOCK, 3))
        self._noise_at[i] = 0
        self.in_flight[i] = 0.0

    def send(self, u_R: np.ndarray) -> np.ndarray:
        """Queue the commands ``u_R`` (N,) in m/s; returns the ones acting now (``u_R`` itself without a delay)."""
        queue = self.in_flight
        if not queue.shape[1]:
            return u_R
        acting = queue[:, 0].copy()
        queue[:, :-1] = queue[:, 1:]
        queue[:, -1] = u_R
        return acting

    def noise(self, indices: np.ndarray, rngs: Sequence[np.random.Generator | None]) -> np.ndarray:
        """The next pose-noise row (3 standard normals) of each sub-env in ``indices``, as (3, len(indices)).

        A sub-env that used up its block draws a new one from its generator ``rngs[i]`` at once.
        """
        rows = self._noise[indices, self._noise_at[indices]].T
        self._noise_at[indices] += 1
        for i in indices[self._noise_at[indices] == NOISE_BLOCK]:
            rng = rngs[i]
            assert rng is not None
            self._noise[i], self._noise_at[i] = rng.standard_normal((NOISE_BLOCK, 3)), 0
        return rows

    def drive(self, motor: tuple[Value, Value, Value], i: int | None = None) -> Drive:
        """The episode's :class:`~omr_gym.dynamics.Drive` with the motors at ``motor``.

        Arrays of every sub-env, or sub-env ``i``'s as floats.
        """
        if i is None:
            t = self.traction
            return Drive(motor, self.lag, self.limit_ratio, (t[0], t[1], t[2]), self.wheel_distance)
        t1, t2, t3 = self.traction[:, i].tolist()
        return Drive(motor, self.lag, float(self.limit_ratio[i]), (t1, t2, t3), float(self.wheel_distance[i]))
