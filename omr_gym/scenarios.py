"""Named initial conditions, and the paper's settings (Section 5).

``"paper"`` is the paper's start reconciled with its Table 1; ``"paper-literal"`` is the
text read literally.  They differ only in the initial orientation: the text gives
theta(0) = pi/4 with theta_d = 3 pi / 2, so |theta_e(0)| = 3 pi / 4, but Table 1's
orientation figures (MSE 0.0027, ISE 3.25 for NC) fit |theta_e(0)| = pi / 4 exactly: with
explicit Euler theta_e shrinks by (1 - k3 u_ref Delta) = 0.9 per step, so
ISE = (pi/4)^2 / (1 - 0.81) = 3.2466, while 3 pi / 4 gives 29.2.  See docs/reproduction.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["PAPER_SETTINGS", "SCENARIOS", "Scenario"]


@dataclass(frozen=True)
class Scenario:
    """A fixed start: robot position (x, y) in m, the virtual vehicle's s0 in m, and the
    orientation either absolute (``theta``, rad) or relative to theta_d(s0) (``theta_e``)."""

    name: str
    x: float
    y: float
    s0: float
    theta: float | None
    theta_e: float | None
    description: str

    def initial_theta(self, theta_d0: float) -> float:
        """theta(0) in rad for a path whose desired orientation at s0 is ``theta_d0``."""
        return self.theta if self.theta is not None else theta_d0 + self.theta_e


#: The paper's values (Section 5); the env's defaults equal them.
PAPER_SETTINGS = {
    "path": "eight",
    "theta_d": 1.5 * math.pi,
    "u_ref": 0.2,
    "q_max": 0.3,
    "k1": 1.1,
    "k2": 0.8,
    "k3": 10.0,
    "Q": (0.1, 1.0, 0.1),
    "R": 0.01,
    "dt": 0.05,
    "episode_seconds": 60.0,
}

SCENARIOS: dict[str, Scenario] = {
    "paper": Scenario(
        "paper", -0.75, 0.1, 0.0, None, -math.pi / 4,
        "Section 5 start (-0.75, 0.1) at s0 = 0, theta(0) = theta_d - pi/4 so that "
        "theta_e(0) = -pi/4 as Table 1 implies",
    ),
    "paper-literal": Scenario(
        "paper-literal", -0.75, 0.1, 0.0, math.pi / 4, None,
        "Section 5 read literally: theta(0) = pi/4 with theta_d = 3 pi/2 (theta_e(0) = 3 pi/4)",
    ),
}
