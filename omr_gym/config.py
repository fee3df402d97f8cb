"""The closed loop's configuration: one dataclass, the paper's values as its defaults.

:class:`EnvConfig` is the single source of the env's settings.  Its fields *are* the
keyword arguments that the single env (:class:`omr_gym.env.OMRPathFollowEnv`) and the
batched env (:class:`omr_gym.vector_env.OMRPathFollowVectorEnv`) accept besides the path,
plus ``q_max`` as a shortcut for ``robot.q_max``; both envs build it through
:func:`make_config`.  The defaults are the paper's Section 5 (u_ref = 0.2 m/s,
q_max = 0.3 m/s, k1 = 1.1, k2 = 0.8, k3 = 10, Q = diag(0.1, 1, 0.1), R = 0.01,
Delta = 0.05 s); :data:`PAPER` is that default instance.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from omr_gym.choices import Choice
from omr_gym.control_law import ControlGains
from omr_gym.dynamics import Integrator
from omr_gym.perturbation import Perturbation, make_perturbation
from omr_gym.robot import RobotParams
from omr_gym.saturation import Saturation
from omr_gym.validation import as_dataclass, in_range, is_number

__all__ = ["CONFIG_KWARGS", "EPISODE_SECONDS", "PAPER", "ActionScale", "EnvConfig", "Observation", "make_config"]

#: The paper's episode length (Section 5): 60 s, 1200 steps of 0.05 s.
EPISODE_SECONDS = 60.0


class ActionScale(Choice):
    """How the action maps onto the forward velocity u_R (docs/environment.md, "Action").

    ``"physical"``: the action is u_R in m/s, ``Box(0, u_max)`` (the paper's variable; what
    the agents of this project send).  ``"unit"``: the action a in ``Box(-1, 1)`` maps
    affinely onto u_R = (a + 1) u_max / 2, so a fresh Gaussian policy (mean 0) drives at
    u_max / 2 instead of standing still; what the RL recipes use.
    """

    PHYSICAL = "physical"
    UNIT = "unit"


ActionScale._label = "action_scale"  # type: ignore[attr-defined]  # the keyword, in messages


class Observation(Choice):
    """The observation variant (the env docstring's "Observation Space")."""

    ERRORS = "errors"  # (x_e, y_e, theta_e), Eq. 7
    EXTENDED = "extended"  # the errors plus what generalises across paths
    EXTENDED_HISTORY = "extended+history"  # plus the d commands in flight under a delay (docs/robustness.md)


@dataclass(frozen=True)
class EnvConfig:
    """Everything that fixes the closed loop; agents (the MPC) read it from ``env.config``.

    Strings are accepted for the enumerated fields and dicts for ``robot`` and ``gains``;
    the instance holds the parsed values and validates itself (``ValueError`` naming the
    field and, for a number, its range: :data:`omr_gym.validation.RANGES`, docs/environment.md,
    "Ranges").

    Attributes:
        robot: geometry and wheel limit (L_w = 0.2 m, delta = pi/6, q_max = 0.3 m/s).
        gains: the law's gains k1, k2, k3 and eps (Eq. 9).
        u_ref: desired forward velocity in m/s (0.2).
        u_max: upper bound of the action u_R in m/s (0.4, the paper's Section 2 bound).
        dt: sampling period Delta in s (0.05).
        integrator: ``"euler"`` (the paper's) or ``"exact"`` for the held velocity.
        saturation: wheel saturation strategy, ``"clip"`` (VC, default), ``"none"`` (NC),
            ``"scale"`` (VS) or ``"priority"`` (TP).
        priority_share: TP's guaranteed translational share of q_max, in [0, 1].
        Q: diagonal weights of (x_e, y_e, theta_e) in the stage cost.
        R: weight of (u_R - u_ref)^2 in the stage cost, (s/m)^2.
        wheel_penalty: weight of sum_i max(0, |q_i| - q_max)^2 (0: the paper's cost).
        max_distance: the episode terminates farther than this from the path, in m.
        observation: ``"errors"``, ``"extended"`` or ``"extended+history"`` (the extended
            values and the u_R still in flight under an actuation delay).
        action_scale: ``"physical"`` (u_R in m/s, default) or ``"unit"`` ([-1, 1] onto
            [0, u_max]); ``info["action"]`` is u_R in m/s either way.
        perturbation: how the simulated robot differs from the law's model: a preset name
            (``"nominal"``, the default and the paper's robot, ``"mild"``, ``"realistic"``,
            ``"harsh"``), a :class:`~omr_gym.perturbation.Perturbation` or a dict of its
            fields (docs/robustness.md).
        perturbation_scale: factor on every range of ``perturbation`` (0: nominal, 2: twice
            the ranges; the delay rounds to whole steps); :attr:`plant` is the result.
    """

    robot: RobotParams = field(default_factory=RobotParams)
    gains: ControlGains = field(default_factory=ControlGains)
    u_ref: float = 0.2
    u_max: float = 0.4
    dt: float = 0.05
    integrator: Integrator = Integrator.EULER
    saturation: Saturation = Saturation.CLIP
    priority_share: float = 0.5
    Q: tuple[float, float, float] = (0.1, 1.0, 0.1)
    R: float = 0.01
    wheel_penalty: float = 0.0
    max_distance: float = 1.5
    observation: Observation = Observation.ERRORS
    action_scale: ActionScale = ActionScale.PHYSICAL
    perturbation: Perturbation = field(default_factory=Perturbation)
    perturbation_scale: float = 1.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: the parsed values replace the given ones once
        set_(self, "robot", as_dataclass(RobotParams, self.robot, "robot"))
        set_(self, "gains", as_dataclass(ControlGains, self.gains, "gains"))
        set_(self, "integrator", Integrator.parse(self.integrator))
        set_(self, "saturation", Saturation.parse(self.saturation))
        set_(self, "observation", Observation.parse(self.observation))
        set_(self, "action_scale", ActionScale.parse(self.action_scale))
        for name in ("priority_share", "u_ref", "u_max", "dt", "max_distance", "R", "wheel_penalty"):
            set_(self, name, in_range(name, getattr(self, name)))
        set_(self, "Q", _weights(self.Q))
        set_(self, "perturbation", make_perturbation(self.perturbation))
        set_(self, "perturbation_scale", in_range("perturbation_scale", self.perturbation_scale))
        self.perturbation.scaled(self.perturbation_scale)  # a scaled range out of bounds fails here
        if self.u_ref > self.u_max:
            raise ValueError(f"u_ref ({self.u_ref}) must not exceed u_max ({self.u_max})")

    @property
    def plant(self) -> Perturbation:
        """The perturbation in effect: ``perturbation`` scaled by ``perturbation_scale``."""
        return self.perturbation.scaled(self.perturbation_scale)


#: The keyword arguments both envs pass on to :func:`make_config`.
CONFIG_KWARGS: tuple[str, ...] = (*(f.name for f in fields(EnvConfig)), "q_max")


def make_config(**kwargs: Any) -> EnvConfig:
    """The validated :class:`EnvConfig` for the envs' keyword arguments.

    Args:
        **kwargs: fields of :class:`EnvConfig`, and ``q_max`` (m/s) to change only the
            robot's wheel limit.  ``None`` for ``robot``, ``gains`` or ``q_max`` keeps the
            default.

    Raises:
        ValueError: an unknown keyword or a value out of range (the message names it).
    """
    unknown = set(kwargs) - set(CONFIG_KWARGS)
    if unknown:
        raise ValueError(f"unknown env arguments {sorted(unknown)}; valid: path, theta_d, {', '.join(CONFIG_KWARGS)}")
    q_max = kwargs.pop("q_max", None)
    config = EnvConfig(**{k: v for k, v in kwargs.items() if v is not None or k not in ("robot", "gains")})
    if q_max is not None:
        config = replace(config, robot=replace(config.robot, q_max=in_range("q_max", q_max, "robot.q_max")))
    return config


def _weights(Q: Any) -> tuple[float, float, float]:
    try:
        values = tuple(Q)
    except TypeError:
        values = ()
    if len(values) != 3 or not all(is_number(v) for v in values):
        shown = f"an array of shape {np.shape(Q)}" if hasattr(Q, "shape") else repr(Q)
        raise ValueError(f"Q must be three non-negative weights (the diagonal of Q), got {shown}")
    q0, q1, q2 = (in_range("Q", v) for v in values)
    return q0, q1, q2


#: The paper's configuration (Section 5), the envs' default.
PAPER = EnvConfig()
