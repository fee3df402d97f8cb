"""The stage cost of the paper's MPC (Eq. 11), which is minus the env's reward."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from omr_gym.backend import NUMPY, Namespace, Value, new_named
from omr_gym.config import EnvConfig
from omr_gym.control_law import LawOutput
from omr_gym.dynamics import LawEvaluation

__all__ = ["SATURATION_TOLERANCE", "StageCost", "exceeds", "over_limit", "stage_cost"]

#: Relative round-off allowed before a commanded wheel speed counts as over q_max
#: (``info["saturated"]``): |q_i| > q_max (1 + 1e-9).  The saturation strategy itself acts
#: on any excess; a float32 action cast moves u_R by up to 6e-8 relative, which is why the
#: guard (:mod:`omr_gym.guard`) keeps 1e-6 inside the limit.
SATURATION_TOLERANCE = 1e-9


class StageCost(NamedTuple):
    """One step's cost; the reward is ``-(tracking + speed + wheel)``.

    Attributes:
        tracking: x^T Q x at the sampling instant, x = (x_e, y_e, theta_e).
        speed: R (u_R - u_ref)^2.
        wheel: ``wheel_penalty`` * sum_i max(0, |q_i| - q_max)^2 (0 by default).
        saturated: whether a commanded |q_i| exceeds q_max (1 + SATURATION_TOLERANCE).
        constraint: the step's constraint cost (``info["cost"]``), in m/s x s: Delta times
            how far the peak commanded wheel speed exceeds the wheel limit, 0 within it (to
            SATURATION_TOLERANCE).  Its sum over an episode is the integral of the excess.
    """

    tracking: Value
    speed: Value
    wheel: Value
    saturated: Value
    constraint: Value

    @property
    def total(self) -> Value:
        """Tracking + speed + wheel (minus the reward)."""
        return self.tracking + self.speed + self.wheel


def over_limit(law: LawOutput, u_R: Value, q_limit: Value) -> Value:
    """Whether the wheel speeds commanded with u_R >= 0 exceed ``q_limit`` (m/s) beyond :data:`SATURATION_TOLERANCE`.

    The peak commanded wheel speed is ``law.peak * u_R`` (:class:`~omr_gym.control_law.LawOutput`).
    ``info["saturated"]`` is this against the nominal q_max; ``info["truth"]["saturated"]``
    against the true limit of a perturbed robot.
    """
    return exceeds(law.peak * u_R, q_limit)


def exceeds(peak_speed: Value, q_limit: Value) -> Value:
    """Whether a peak commanded wheel speed (m/s, ``law.peak * u_R``) exceeds ``q_limit`` beyond the tolerance.

    :func:`over_limit` of a peak already formed (:func:`stage_cost` forms it once for its three uses).
    """
    return peak_speed > q_limit * (1.0 + SATURATION_TOLERANCE)


def stage_cost(
    config: EnvConfig, ev: LawEvaluation, u_R: Value, xp: Namespace = NUMPY, q_limit: Value = None
) -> StageCost:
    """The stage cost of a step with forward velocity u_R (m/s) (see :class:`StageCost`).

    ``ev`` is the law evaluated at the sampling instant (on a perturbed robot: the law the
    robot computes, with the true errors); ``xp`` the backend namespace.  The weights are
    ``config.Q``, ``config.R`` (about ``config.u_ref``) and ``config.wheel_penalty``; the MPC's
    prediction prices its steps with the same function (its weights in a copy of the config).
    ``q_limit``: the wheel limit in m/s the constraint cost is measured against (a perturbed
    robot's true limit); None for ``config.robot.q_max``.
    """
    law, q_max, Q = ev.law, config.robot.q_max, config.Q
    tracking = Q[0] * ev.x_e**2 + Q[1] * ev.y_e**2 + Q[2] * ev.theta_e**2
    speed = config.R * (u_R - config.u_ref) ** 2
    peak = law.peak * u_R  # the peak commanded wheel speed (over_limit's product), formed once
    saturated = exceeds(peak, q_max)
    if q_limit is None:
        q_limit, violated = q_max, saturated
    else:
        violated = exceeds(peak, q_limit)
    if xp.name == "math":
        constraint = config.dt * (peak - q_limit) if violated else 0.0
        if not (config.wheel_penalty and saturated):
            return new_named(StageCost, (tracking, speed, 0.0, saturated, constraint))
    else:
        constraint = xp.where(violated, config.dt * (peak - q_limit), 0.0)
        if xp.name == "numpy" and not config.wheel_penalty:
            return StageCost(tracking, speed, np.zeros(np.shape(tracking)), saturated, constraint)
    e1, e2, e3 = (xp.maximum(xp.abs(q * u_R) - q_max, 0.0) for q in (law.q1, law.q2, law.q3))
    wheel = config.wheel_penalty * (e1 * e1 + e2 * e2 + e3 * e3)
    return StageCost(tracking, speed, wheel, saturated, constraint)
