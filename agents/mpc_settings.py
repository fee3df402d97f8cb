"""The MPC expert's settings (:class:`MPCSettings`) and the paper's two presets (:data:`MPC_PRESETS`).

Every field is checked on construction: a bad value raises ``ValueError`` naming the
setting, the expected range and the value received (docs/mpc.md, "Settings").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from omr_gym.validation import is_number, non_negative_float, non_negative_int, positive_float, positive_int

__all__ = ["MPC_PRESETS", "SOLVERS", "MPCSettings"]

#: The solvers of the NLP: the Gauss-Newton SQP (:mod:`agents.sqp`) and CasADi's ``nlpsol`` references.
SOLVERS = ("sqp", "ipopt", "sqpmethod")


@dataclass(frozen=True)
class MPCSettings:
    """Settings of the MPC expert (units: m/s for speeds and tolerances on u_R).

    Attributes:
        horizon: N, prediction and control horizon in sampling steps (T_p = T_C = N Delta).
        Q: diagonal of the state weight for (x_e, y_e, theta_e); None takes ``env.config.Q``.
        R: weight of (u_R - u_ref)^2; None takes ``env.config.R``.
        u_min: lower bound on u_R in m/s (0: the robot may stop).
        u_max: upper bound on u_R in m/s; None takes ``env.config.u_max``.
        solver: ``"sqp"`` (Gauss-Newton SQP + DAQP, default), ``"ipopt"`` or ``"sqpmethod"``.
        tol: the SQP stops when a full step changes no input by more than ``tol`` m/s.
        feasibility_tol: largest accepted excess of a predicted wheel speed over q_max, m/s;
            a solution beyond it counts as a failure.
        max_iter: iteration limit of the solver (0 makes every solve fail: a test hook).
        jit: compile the SQP's model function with the system C compiler (paths with SX
            support); about three seconds per new path for N = 15, then about four times
            faster.  Falls back to CasADi's virtual machine if compilation fails.
        jit_flags: compiler flags for ``jit``.
        solver_options: extra options, passed to ``nlpsol`` for ``"ipopt"``/``"sqpmethod"``
            or to DAQP (key ``"daqp"``) for ``"sqp"``.
        progress_speed: lower bound in m/s on the first input u_0, capped by the guarded largest
            feasible u_R at the current state (so it never makes the problem infeasible): the
            robot always moves, and the law, which converges per metre travelled, always
            converges.  None takes u_ref / 2; 0 removes the bound.
        terminal_weight: factor on the terminal cost V_f(x_N), the law's cost-to-go estimate
            (:func:`agents.mpc_model.terminal_residuals`); 0 gives the paper's cost without a terminal term.
    """

    horizon: int = 15
    Q: tuple[float, float, float] | None = None
    R: float | None = None
    u_min: float = 0.0
    u_max: float | None = None
    solver: str = "sqp"
    tol: float = 1e-9
    feasibility_tol: float = 1e-9
    max_iter: int = 100
    jit: bool = True
    jit_flags: tuple[str, ...] = ("-O1",)
    solver_options: dict = field(default_factory=dict)
    terminal_weight: float = 1.0
    progress_speed: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: the checked values replace the given ones once
        set_(self, "horizon", positive_int("MPCSettings.horizon (steps)", self.horizon))
        set_(self, "max_iter", non_negative_int("MPCSettings.max_iter", self.max_iter))
        for name in ("terminal_weight", "u_min"):
            set_(self, name, non_negative_float(f"MPCSettings.{name}", getattr(self, name)))
        for name in ("tol", "feasibility_tol"):
            set_(self, name, positive_float(f"MPCSettings.{name}", getattr(self, name)))
        for name in ("progress_speed", "R"):
            value = getattr(self, name)
            set_(self, name, None if value is None else non_negative_float(f"MPCSettings.{name}", value))
        if self.u_max is not None:
            set_(self, "u_max", positive_float("MPCSettings.u_max (m/s)", self.u_max))
            if self.u_max < self.u_min:
                raise ValueError(f"MPCSettings.u_min ({self.u_min}) must not exceed u_max ({self.u_max})")
        if self.Q is not None:
            q = np.asarray(self.Q, dtype=object).ravel()
            if q.shape != (3,) or not all(is_number(v) for v in q):
                raise ValueError(f"MPCSettings.Q must be three non-negative finite weights, got {self.Q!r}")
            q0, q1, q2 = (non_negative_float("MPCSettings.Q", v) for v in q)
            set_(self, "Q", (q0, q1, q2))
        if self.solver not in SOLVERS:
            raise ValueError(f"MPCSettings.solver must be one of {SOLVERS}, got {self.solver!r}")
        if not isinstance(self.jit, bool):
            raise ValueError(f"MPCSettings.jit must be True or False, got {self.jit!r}")
        if isinstance(self.jit_flags, str) or not all(isinstance(f, str) for f in self.jit_flags):
            raise ValueError(f"MPCSettings.jit_flags must be a sequence of strings, got {self.jit_flags!r}")
        set_(self, "jit_flags", tuple(self.jit_flags))
        if not isinstance(self.solver_options, dict):
            raise ValueError(f"MPCSettings.solver_options must be a dict, got {self.solver_options!r}")


#: The paper's two MPC columns of Table 1 (T_p = T_C = 3 Delta and 15 Delta).
MPC_PRESETS = {"MPC3": MPCSettings(horizon=3), "MPC15": MPCSettings(horizon=15)}
