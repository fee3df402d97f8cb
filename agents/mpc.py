"""The MPC expert: the forward velocity u_R that the paper's MPC chooses (Section 4.1, Eq. 11-12).

At every sampling instant the agent solves, for the current pose and arc length,

    min_u   sum_{k=1..N} x_k^T Q x_k + R (u_{k-1} - u_ref)^2 + V_f(x_N)
    s.t.    z_{k+1} = closed_loop_step(z_k, u_k)              (the env's own step, no saturation)
            |u_k g_i(z_k)| <= q_max, i = 1, 2, 3, k = 0..N-1   (commanded wheel speeds, Eq. 4 and 9)
            u_min <= u_k <= u_max
            u_0 >= min(progress_speed, (1 - GUARD_MARGIN) u_feasible(z_0))

with z = (x, y, theta, s), x_k = (x_e, y_e, theta_e) at z_k (Eq. 7) and T_p = T_C = N steps.
The cost takes the errors at the states 1..N *after* each input: the error at z_0 does not
depend on the inputs, so it would only shift the cost.  The wheel constraint is imposed at the
sampling instants 0..N-1; the law is held over each step, so it bounds the wheels over the
whole step (omr_gym.dynamics).  The first input is sent, the rest warm-starts the next solve.

Two parts are not in the paper; without them the robot parks far off the path from some starts
(stopping is a stationary point of a finite horizon's cost when every move first raises the
next N errors).  The terminal cost V_f (:func:`terminal_residuals`) is the law's cost-to-go at
u_ref, from its Lyapunov function; the progress bound keeps the first input above
``progress_speed`` (u_ref / 2) or the wheel limit, whichever is lower (docs/mpc.md).

The prediction model is :func:`omr_gym.dynamics.evaluate_law` and :func:`omr_gym.dynamics.advance`
evaluated on CasADi symbols, the functions the simulator runs on floats, so a predicted
trajectory equals the simulated one (tests/test_mpc.py checks it to 1e-9).

Solvers (``MPCSettings.solver``):

``"sqp"`` (default)
    A Gauss-Newton SQP.  One CasADi function returns the residuals sqrt(Q) x_k and those
    of V_f, their Jacobian, the wheel constraints and their Jacobian, and the QP's Hessian,
    gradient and bounds, written straight into DAQP's input buffers (sensitivities by
    the chain rule through the per-step Jacobians, so the graph stays linear in N instead of
    expanding the path's Fourier series once per input); DAQP solves each dense QP.  Both are
    called through CasADi's buffer interface (no conversion per call) and the function is
    compiled with the system C compiler when ``jit`` is set.  Steps are globalised by an l1
    merit line search; it stops when a full step is below ``tol``.
``"ipopt"``, ``"sqpmethod"``
    CasADi's ``nlpsol`` on the same NLP written plainly in MX (a reference and a fallback for
    machines without a C compiler; much slower).

If a solve fails (iteration limit, infeasible QP, a point that breaks the wheel limit, a
CasADi error), the agent sends the safe speed min(u_ref, largest feasible u_R) and counts a
failure; malformed ``info`` raises ``ValueError``.  Whatever is sent passes through
:func:`omr_gym.guard.guard_speed`, so the commanded wheels stay within q_max at the current
state, also after the cast to the action space's float32.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field, fields, replace
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from agents.jit import NoCompiler, compile_function
from omr_gym.backend import MATH, casadi_ops
from omr_gym.cost import stage_cost
from omr_gym.dynamics import Drive, State, advance, evaluate_law
from omr_gym.guard import guard_speed
from omr_gym.validation import is_number, non_negative_float, non_negative_int, positive_float, positive_int

__all__ = [
    "MPC_PRESETS",
    "NOMINAL",
    "HorizonExpressions",
    "MPCAgent",
    "MPCSettings",
    "MPCSolution",
    "Structure",
    "horizon_expressions",
    "reference_nlp",
    "terminal_residuals",
]

SOLVERS = ("sqp", "ipopt", "sqpmethod")

#: Relative slack in the merit line search's Armijo test (round-off of the cost near optimum).
_ARMIJO = 1e-4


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
            (:func:`terminal_residuals`); 0 gives the paper's cost without a terminal term.
    """

    horizon: int = 15
    Q: tuple[float, float, float] | None = None
    R: float | None = None
    u_min: float = 0.0
    u_max: float | None = None
    solver: str = "sqp"
    tol: float = 1e-9
    feasibility_tol: float = 1e-9
    max_iter: int = 50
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


class MPCSolution(NamedTuple):
    """One solve: the input sequence u (N,) in m/s, the optimal cost, iterations, success."""

    u: np.ndarray
    cost: float
    iterations: int
    success: bool
    lam_g: np.ndarray  # (3N,) multipliers of the wheel constraints
    lam_x: np.ndarray  # (N,) multipliers of the bounds


# --------------------------------------------------------------------------------------
# Prediction model
# --------------------------------------------------------------------------------------


class _Problem(NamedTuple):
    """What fixes one NLP: model (path, robot, gains, dt, integrator) and cost/bounds."""

    path: Any
    config: Any
    horizon: int
    Q: tuple[float, float, float]
    R: float
    u_ref: float
    u_min: float
    u_max: float
    q_max: float
    terminal_weight: float


def terminal_residuals(x_e: Any, y_e: Any, theta_e: Any, problem: _Problem, xp: Any = ca) -> list[Any]:
    """Residuals whose squared sum is the terminal cost V_f, the law's cost-to-go from x_N.

    With rho = x_e^2 + y_e^2 (the law's Lyapunov function, invariant under the rotation of
    the path frame, so its decrease does not depend on the curvature),

        V_f = w / (u_ref Delta) * [rho (Q_x / (2 k1) + Q_y / (3 k2) sqrt(rho + eps^2))
                                   + Q_theta theta_e^2 / (2 k3)]

    is what the stage cost sums to when the law drives on at u_ref: per metre travelled,
    rho falls by 2 (k1 x_e^2 + y_e sin sigma) and theta_e^2 by 2 k3 theta_e^2 (Eq. 9-10), so
    V_f falls per step by at least the tracking stage cost (docs/mpc.md, "Terminal cost").
    It makes stopping cost what it really costs: the error stays, V_f does not fall.

    Args:
        x_e: along-track error at the horizon's last state, m (a float, an array or a
            CasADi symbol; likewise the other two).
        y_e: cross-track error, m.
        theta_e: orientation error, rad.
        problem: the MPC's problem (``agent.model.problem``): weights, gains, u_ref, Delta and
            ``terminal_weight`` w.
        xp: the namespace with ``sqrt`` for the inputs (``casadi`` or ``numpy``).

    Returns:
        Three residuals [sqrt(W(rho)) x_e, sqrt(W(rho)) y_e, c theta_e] with V_f their squared sum.
    """
    gains, dt = problem.config.gains, problem.config.dt
    q_x, q_y, q_th = problem.Q
    scale = problem.terminal_weight / (problem.u_ref * dt)
    rho = x_e * x_e + y_e * y_e
    w = xp.sqrt(scale * (q_x / (2.0 * gains.k1) + q_y / (3.0 * gains.k2) * xp.sqrt(rho + gains.eps**2)))
    return [w * x_e, w * y_e, math.sqrt(scale * q_th / (2.0 * gains.k3)) * theta_e]


class Structure(NamedTuple):
    """What fixes the shape of an MPC's prediction model (:func:`horizon_expressions`).

    Attributes:
        delay_steps: d, the commands in flight at the sampling instant: the first d inputs
            of the horizon are parameters, the solver chooses the other N - d.
        lag: the motor lag's factors (a, b) (:func:`omr_gym.perturbation.lag_factors`), or
            None: with a lag the three motor speeds are predicted states.
        plant: whether the robot's traction, wheel distance and wheel limit are parameters
            of the prediction (a plant-aware MPC); False: the paper's robot, whose model
            has only the state as parameters.
    """

    delay_steps: int = 0
    lag: tuple[float, float] | None = None
    plant: bool = False

    @property
    def n_state(self) -> int:
        """Predicted state: (x, y, theta, s) and, with a lag, the three motor speeds."""
        return 7 if self.lag is not None else 4

    @property
    def q_max_index(self) -> int | None:
        """The parameter vector's entry that holds the wheel limit (after the state, traction and L_w), or None."""
        return self.n_state + 4 if self.plant else None

    @property
    def n_parameters(self) -> int:
        """The parameters: the state, and for a plant the traction (3), L_w, the limit and the commands in flight."""
        return self.n_state + 5 + self.delay_steps if self.plant else self.n_state


#: The paper's robot: the nominal MPC's model.
NOMINAL = Structure()


def _stage_function(problem: _Problem, structure: Structure, sym: Any) -> ca.Function:
    """One step of the closed loop on symbols, with its Jacobians: the env's own step.

    (z, u[, c]) -> (x_e, y_e, theta_e) at z, wheel speeds per unit u_R at z, next z, and
    d errors / dz, d wheels / dz, d next / dz, d next / du, where c = (c_1, c_2, c_3, L_w)
    (traction and wheel distance) for a plant-aware model.  No saturation: the wheel
    constraint keeps the commanded speeds within the limit.
    """
    cfg = problem.config
    xp = casadi_ops()
    z, u = sym.sym("z", structure.n_state), sym.sym("u")
    state = State(z[0], z[1], z[2], z[3])
    ev: Any = evaluate_law(state, problem.path, cfg, xp)
    inputs, drive = [z, u], None
    if structure.plant:
        c = sym.sym("c", 4)
        inputs.append(c)
        motor = (z[4], z[5], z[6]) if structure.lag is not None else (0.0, 0.0, 0.0)
        drive = Drive(motor, structure.lag, 1.0, (c[0], c[1], c[2]), c[3])
    moved = advance(state, u, ev.law, cfg, None, drive, xp)
    e = ca.vertcat(ev.x_e, ev.y_e, ev.theta_e)
    g = ca.vertcat(ev.law.q1, ev.law.q2, ev.law.q3)
    nxt = [moved.x, moved.y, moved.theta, moved.s]
    if structure.lag is not None:
        nxt += list(moved.motor)
    z_next = ca.vertcat(*nxt)
    return ca.Function(
        "omr_stage",
        inputs,
        [e, g, z_next, ca.jacobian(e, z), ca.jacobian(g, z), ca.jacobian(z_next, z), ca.jacobian(z_next, u)],
    )


#: A CasADi symbolic matrix, ``ca.SX`` or ``ca.MX`` (the path decides); Any because the two
#: types' operators do not mix under mypy.
Symbolic = Any


class HorizonExpressions(NamedTuple):
    """The horizon's rollout on symbols, with sensitivities with respect to the inputs.

    Attributes:
        u: the inputs u_0..u_{N-1} (N,), m/s.
        p: the parameters (x, y, theta, s) at the sampling instant (4,).
        residuals: sqrt(Q) x_k for k = 1..N, then the terminal residuals (3N + 3,); their
            squared sum is the tracking part of the cost.
        residual_jacobian: d residuals / du, dense (3N + 3, N).
        wheels: commanded wheel speeds u_k g(z_k), k = 0..N-1 (3N,), m/s.
        wheel_jacobian: d wheels / du, dense (3N, N).
        states: z_0..z_N as columns (4, N + 1).
        errors: x_0..x_N as columns (3, N + 1).
    """

    u: Symbolic
    p: Symbolic
    residuals: Symbolic
    residual_jacobian: Symbolic
    wheels: Symbolic
    wheel_jacobian: Symbolic
    states: Symbolic
    errors: Symbolic

    @classmethod
    def stack(cls, u: Symbolic, p: Symbolic, *rows: list) -> HorizonExpressions:
        """The expressions from the per-step lists a horizon's unrolling builds.

        ``rows`` are the lists of residuals, their Jacobians, wheel speeds, their Jacobians
        (stacked as rows), states and errors (as columns), in the order of the fields.
        """
        res, jac_res, wheels, jac_wheels, states, errors = rows
        return cls(
            u,
            p,
            ca.vertcat(*res),
            ca.densify(ca.vertcat(*jac_res)),
            ca.vertcat(*wheels),
            ca.densify(ca.vertcat(*jac_wheels)),
            ca.horzcat(*states),
            ca.horzcat(*errors),
        )


def _terminal_function(problem: _Problem, sym: Any) -> ca.Function:
    """The function e = (x_e, y_e, theta_e) -> terminal residuals and their Jacobian d/de (3, 3)."""
    e = sym.sym("e", 3)
    t = ca.vertcat(*terminal_residuals(e[0], e[1], e[2], problem))
    return ca.Function("omr_terminal", [e], [t, ca.jacobian(t, e)])


def horizon_expressions(problem: _Problem, sym: Any, structure: Structure = NOMINAL) -> HorizonExpressions:
    """Rollout over the horizon with sensitivities d z_k / d u by the chain rule.

    Steps 0..d-1 take the commands in flight (parameters), steps d..N-1 the N - d inputs; the
    wheel rows are those of the chosen inputs; the cost has the errors at z_1..z_N and the
    terminal cost.  The per-step Jacobians of one stage function are chained
    (Z_{k+1} = A_k Z_k + B_k e_k^T), so the graph grows linearly in N instead of expanding
    the path once per input.

    Args:
        problem: the NLP's model and weights.
        sym: ``ca.SX`` or ``ca.MX``.
        structure: the model's shape (:class:`Structure`); the paper's robot by default.
    """
    N, d, nz = problem.horizon, structure.delay_steps, structure.n_state
    n = N - d
    stage, terminal = _stage_function(problem, structure, sym), _terminal_function(problem, sym)
    u, p = sym.sym("u", n), sym.sym("p", structure.n_parameters)
    z = p[0:nz]
    constants = [p[nz : nz + 4]] if structure.plant else []
    in_flight = [p[nz + 5 + k] for k in range(d)]
    sqrt_q = ca.diag(ca.DM(np.sqrt(problem.Q)))
    Z = sym.zeros(nz, n)  # d z_k / d u: zero until the first chosen input acts
    res, jac_res, wheels, jac_wheels, states, errors = [], [], [], [], [z], []
    for k in range(N + 1):
        u_k = 0.0 if k == N else (in_flight[k] if k < d else u[k - d])
        e_k, g_k, z_next, de, dg, A, B = stage(z, u_k, *constants)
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
            jac_wheels.append(u_k * (dg @ Z) + g_k @ unit)  # d(u_k g(z_k)) / du
            Z = A @ Z + B @ unit
        z = z_next
        states.append(z)
    return HorizonExpressions.stack(u, p, res, jac_res, wheels, jac_wheels, states, errors)


def reference_nlp(problem_or_env, horizon: int | None = None, sym=ca.MX, terminal_weight: float = 1.0) -> dict:
    """The same NLP written plainly (the law and one advance per predicted state), for ``nlpsol``.

    Used by the ``"ipopt"`` and ``"sqpmethod"`` solvers and as the benchmark's baseline.

    Args:
        problem_or_env: an env (its config, path and cost) or the MPC's problem.
        horizon: N for an env (default 15); ignored for a problem.
        sym: ``ca.MX`` or ``ca.SX``.
        terminal_weight: w of the terminal cost for an env; ignored for a problem.

    Returns:
        ``{"x": u (N,), "p": (x, y, theta, s), "f": cost, "g": wheel speeds (3N,)}`` with the
        bounds ``lbx``, ``ubx``, ``lbg``, ``ubg`` beside them.
    """
    if isinstance(problem_or_env, _Problem):
        problem = problem_or_env
    else:
        settings = MPCSettings(horizon=horizon or 15, terminal_weight=terminal_weight)
        problem = _problem_for_env(problem_or_env, settings, problem_or_env.unwrapped.path)
    cfg, N = problem.config, problem.horizon
    weights = replace(cfg, Q=problem.Q, R=problem.R)  # the env's stage cost with the MPC's weights
    xp = casadi_ops()
    u, p = sym.sym("u", N), sym.sym("p", 4)
    state = State(p[0], p[1], p[2], p[3])
    cost, wheels = 0, []
    ev: Any = evaluate_law(state, problem.path, cfg, xp)
    for k in range(N):  # the law once per predicted state: for the wheels here and the cost below
        moved = advance(state, u[k], ev.law, cfg, None, None, xp)
        wheels += list(moved.commanded)
        state = State(moved.x, moved.y, moved.theta, moved.s)
        ev = evaluate_law(state, problem.path, cfg, xp)
        stage = stage_cost(weights, ev, u[k], xp)
        cost += stage.tracking + stage.speed
    cost += sum(t**2 for t in terminal_residuals(ev.x_e, ev.y_e, ev.theta_e, problem))
    return {
        "x": u,
        "p": p,
        "f": cost,
        "g": ca.vertcat(*wheels),
        "lbx": np.full(N, problem.u_min),
        "ubx": np.full(N, problem.u_max),
        "lbg": np.full(3 * N, -problem.q_max),
        "ubg": np.full(3 * N, problem.q_max),
    }


def _problem_for_env(env, settings: MPCSettings, path) -> _Problem:
    cfg = env.unwrapped.config
    q = cfg.Q if settings.Q is None else settings.Q
    return _Problem(
        path=path,
        config=cfg,
        horizon=int(settings.horizon),
        Q=(float(q[0]), float(q[1]), float(q[2])),
        R=float(cfg.R if settings.R is None else settings.R),
        u_ref=float(cfg.u_ref),
        u_min=float(settings.u_min),
        u_max=float(cfg.u_max if settings.u_max is None else settings.u_max),
        q_max=float(cfg.robot.q_max),
        terminal_weight=float(settings.terminal_weight),
    )


def _set_buffer(setter: Any, i: int, array: np.ndarray) -> None:
    """Bind ``array`` (contiguous float64) to argument or result ``i`` of a CasADi buffer.

    The binding reads the size from the memoryview (the type stubs ask for it separately).
    """
    setter(i, array.data)


def _bind(fn: ca.Function, inputs: list[np.ndarray]):
    """A zero-copy evaluator of ``fn``: inputs and outputs bound once as NumPy arrays."""
    buf, trigger = fn.buffer()
    outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
    for i, a in enumerate(inputs):
        _set_buffer(buf.set_arg, i, a)
    for i, a in enumerate(outputs):
        _set_buffer(buf.set_res, i, a)
    return buf, trigger, outputs


def _sqp_outputs(problem: _Problem, ex: HorizonExpressions, q_max: Any = None) -> dict[str, Any]:
    """Everything one SQP iteration needs at u, as expressions of (u, p).

    The Gauss-Newton QP in the step d (``h``, ``g``, the wheel rows ``a`` with bounds
    ``lba``/``uba`` and the bounds ``lbx``/``ubx`` on d), the cost and the l1 violation of
    the wheel limit (m/s), besides the residuals and wheel speeds with their Jacobians.
    Computing them in the (compiled) function leaves no NumPy work to the iteration.
    ``q_max`` is the wheel limit (m/s; a float or an entry of ``ex.p``), None for the
    problem's.  The number of inputs is that of ``ex.u``.
    """
    N, R = ex.u.numel(), problem.R
    if q_max is None:
        q_max = problem.q_max
    du = ex.u - problem.u_ref
    jr = ex.residual_jacobian
    outputs = {
        "r": ex.residuals,
        "jr": jr,
        "c": ex.wheels,
        "jc": ex.wheel_jacobian,
        "h": 2.0 * (jr.T @ jr) + (2.0 * R + 1e-12) * ca.DM.eye(N),  # positive definite
        "g": 2.0 * (jr.T @ ex.residuals + R * du),
        "lba": -q_max - ex.wheels,
        "uba": q_max - ex.wheels,
        "lbx": problem.u_min - ex.u,
        "ubx": problem.u_max - ex.u,
        "merit": ca.vertcat(
            ca.sumsqr(ex.residuals) + R * ca.sumsqr(du),
            ca.sum1(ca.fmax(ca.fabs(ex.wheels) - q_max, 0.0)),
            ca.mmax(ca.fabs(ex.wheels)),
        ),
    }
    return {name: ca.densify(expr) for name, expr in outputs.items()}  # the buffers are dense arrays


def _nlpsol_options(settings: MPCSettings) -> dict[str, Any]:
    """Options of CasADi's ``nlpsol`` for the ``"ipopt"`` and ``"sqpmethod"`` solvers."""
    quiet_qp = {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
    opts: dict[str, Any] = {
        "ipopt": {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(settings.max_iter),
            "ipopt.tol": settings.tol,
            "ipopt.bound_relax_factor": 0.0,  # hard wheel limit, no relaxation
            "error_on_fail": False,
        },
        "sqpmethod": {
            "qpsol": "qrqp",
            "print_time": False,
            "print_iteration": False,
            "print_header": False,
            "print_status": False,
            "error_on_fail": False,
            "max_iter": int(settings.max_iter),
            "tol_pr": settings.tol,
            "tol_du": settings.tol,
            "qpsol_options": quiet_qp,
        },
    }[settings.solver]
    opts.update(settings.solver_options)
    return opts


class _Model:
    """The horizon's model and solver for one path, built once and then only evaluated.

    ``structure`` is the prediction model's shape (:class:`Structure`; the paper's robot by
    default, :mod:`agents.mpc_plant` passes a plant's), whose ``q_max_index`` is the entry of
    the parameter vector that holds the wheel limit (None: the problem's fixed ``q_max``).
    """

    def __init__(self, problem: _Problem, settings: MPCSettings, structure: Structure = NOMINAL) -> None:
        t0 = time.perf_counter()
        self.problem, self.settings = problem, settings
        self.q_max = problem.q_max  # the wheel limit of the current solve (m/s)
        self._q_max_index = structure.q_max_index
        sym = ca.SX if problem.path.supports_sx else ca.MX
        ex = horizon_expressions(problem, sym, structure)
        self.rollout = ca.Function(
            "omr_rollout", [ex.u, ex.p], [ex.states, ex.errors, ca.reshape(ex.wheels, 3, ex.wheels.numel() // 3)]
        )
        self.jit = False
        self.solver = settings.solver
        if settings.solver == "sqp":
            self._build_sqp(ex, sym)
        elif structure != NOMINAL:
            raise ValueError(f"this prediction model needs MPCSettings.solver 'sqp', got {settings.solver!r}")
        else:
            nlp = reference_nlp(problem, sym=sym)
            self._nlp = ca.nlpsol(
                "omr_mpc", settings.solver, {k: nlp[k] for k in ("x", "p", "f", "g")}, _nlpsol_options(settings)
            )
            self._bounds = {k: nlp[k] for k in ("lbx", "ubx", "lbg", "ubg")}
        self.build_seconds = time.perf_counter() - t0

    # ---------------------------------------------------------------- sqp internals
    def _build_sqp(self, ex: HorizonExpressions, sym: Any) -> None:
        """The model function (compiled if asked) and the QP, bound to shared NumPy buffers."""
        N, n_r, n_c = ex.u.numel(), ex.residuals.numel(), ex.wheels.numel()
        limit = None if self._q_max_index is None else ex.p[self._q_max_index]
        outputs = _sqp_outputs(self.problem, ex, limit)
        names = list(outputs)
        model = ca.Function("omr_mpc_model", [ex.u, ex.p], list(outputs.values()), ["u", "p"], names)
        if self.settings.jit and sym is ca.SX:
            model, self.jit = _compile(model, [ex.u, ex.p], list(outputs.values()), self.settings.jit_flags)
        self.u, self.p = np.zeros(N), np.zeros(ex.p.numel())
        self._floor = 0.0  # lower bound on u_0 of the current solve (m/s)
        self._model_buf, self._eval, out = _bind(model, [self.u, self.p])
        self._model = model
        arrays = dict(zip(names, out, strict=True))
        self._outputs = arrays  # the buffers hold raw pointers: the arrays must live as long as they do
        self.r, self.c, self._merit = arrays["r"], arrays["c"], arrays["merit"]
        self.jr = arrays["jr"].reshape(n_r, N, order="F")  # views of the output buffers
        self.jc = arrays["jc"].reshape(n_c, N, order="F")
        self.lba, self.uba, self.lbx, self.ubx = (arrays[k] for k in ("lba", "uba", "lbx", "ubx"))
        self._build_qp(N, arrays, n_c)

    def _build_qp(self, N: int, arrays: dict[str, np.ndarray], n_c: int) -> None:
        """DAQP on the dense QP, reading the model's output buffers in place."""
        daqp = {"primal_tol": 1e-12, "iter_limit": 1000}
        daqp.update(self.settings.solver_options.get("daqp", {}))
        qp = ca.conic(
            "omr_mpc_qp",
            "daqp",
            {"h": ca.Sparsity.dense(N, N), "a": ca.Sparsity.dense(n_c, N)},
            {"daqp": daqp, "error_on_fail": False},
        )
        buf, self._qp_eval = qp.buffer()
        self._qp_buf = buf  # keeps the buffer alive
        for name, key in (
            ("h", "h"),
            ("g", "g"),
            ("a", "jc"),
            ("lba", "lba"),
            ("uba", "uba"),
            ("lbx", "lbx"),
            ("ubx", "ubx"),
        ):
            _set_buffer(buf.set_arg, qp.index_in(name), arrays[key])
        self.d, self.lam_a, self.lam_xq = np.zeros(N), np.zeros(n_c), np.zeros(N)
        self._qp_cost = np.zeros(1)
        for name, arr in (("x", self.d), ("cost", self._qp_cost), ("lam_a", self.lam_a), ("lam_x", self.lam_xq)):
            _set_buffer(buf.set_res, qp.index_out(name), arr)
        self.g = arrays["g"]
        self._qp = qp

    def _evaluate(self, u: np.ndarray) -> tuple[float, float]:
        """Model at u: cost and l1 violation of the wheel limit (m/s); fills every output buffer."""
        self.u[:] = u
        self._eval()
        return float(self._merit[0]), float(self._merit[1])

    def _solve_qp(self) -> float:
        """The QP step d at the last evaluated point; returns max |d|.

        NaN if d is not finite or breaks the linearised wheel rows or the bounds (DAQP's
        answer to an infeasible QP).
        """
        pr = self.problem
        self.lbx[0] = max(self.lbx[0], self._floor - self.u[0])  # the progress bound on u_0
        self._qp_eval()
        d = self.d
        d_max = float(np.max(np.abs(d)))
        if not d_max < math.inf:
            return math.nan
        slack = 1e-9 + 1e-7 * d_max
        # lba <= jc d <= uba with lba = -q_max - c, uba = q_max - c, and u_min <= u + d <= u_max
        if float(np.max(np.abs(self.jc @ d + self.c))) > self.q_max + slack:
            return math.nan
        trial = self.u + d
        if float(trial.min()) < pr.u_min - slack or float(trial.max()) > pr.u_max + slack:
            return math.nan
        return d_max

    def _line_search(
        self, u: np.ndarray, d: np.ndarray, merit: float, slope: float, nu: float
    ) -> tuple[float, float, float] | None:
        """Armijo backtracking on the l1 merit: (alpha, cost, violation) at u + alpha d, or None."""
        alpha = 1.0
        while alpha >= 1e-6:
            t_cost, t_viol = self._evaluate(u + alpha * d)
            if t_cost + nu * t_viol <= merit + _ARMIJO * alpha * min(slope, 0.0) + 1e-13 * (1.0 + abs(merit)):
                return alpha, t_cost, t_viol
            alpha *= 0.5
        return None

    def solve(
        self, state: np.ndarray, u0: np.ndarray, lam_g0: np.ndarray, lam_x0: np.ndarray, floor: float = 0.0
    ) -> MPCSolution:
        """Solve the NLP at ``state`` = (x, y, theta, s) from the guess ``u0`` and multipliers.

        The first input is bounded below by ``floor`` (m/s, at most the largest feasible
        u_R at ``state``).
        """
        if self.solver != "sqp":
            return self._solve_nlpsol(state, u0, lam_g0, lam_x0, floor)
        pr, st = self.problem, self.settings
        self.p[:] = state
        if self._q_max_index is not None:
            self.q_max = float(state[self._q_max_index])
        u = np.clip(u0, pr.u_min, pr.u_max)
        u[0] = max(u[0], floor)
        self._floor = floor
        cost, viol = self._evaluate(u)
        nu = max(1.0, 1.1 * float(np.max(np.abs(lam_g0), initial=0.0)))
        d, lam_a = self.d, self.lam_a  # the QP's output buffers
        for it in range(1, st.max_iter + 1):
            d_max = self._solve_qp() if math.isfinite(cost) else math.nan
            if not d_max <= math.inf:
                return MPCSolution(u, cost, it, False, lam_g0, lam_x0)
            if d_max <= st.tol and self._merit[2] <= self.q_max + st.feasibility_tol:
                return MPCSolution(u, cost, it, True, lam_a.copy(), self.lam_xq.copy())  # converged at u
            nu = max(nu, 1.1 * float(np.max(np.abs(lam_a))))
            step = self._line_search(u, d, cost + nu * viol, float(self.g @ d) - nu * viol, nu)
            if step is None:
                return MPCSolution(u, cost, it, False, lam_a.copy(), self.lam_xq.copy())
            alpha, cost, viol = step
            u = u + alpha * d
            if alpha * d_max <= st.tol and self._merit[2] <= self.q_max + st.feasibility_tol:
                return MPCSolution(u, cost, it, True, lam_a.copy(), self.lam_xq.copy())
        return MPCSolution(u, cost, st.max_iter, False, lam_a.copy(), self.lam_xq.copy())

    def _solve_nlpsol(self, state, u0, lam_g0, lam_x0, floor: float) -> MPCSolution:
        pr = self.problem
        bounds = dict(self._bounds)
        bounds["lbx"] = bounds["lbx"].copy()
        bounds["lbx"][0] = max(pr.u_min, floor)
        x0 = np.clip(u0, bounds["lbx"], pr.u_max)
        try:
            res = self._nlp(x0=x0, p=state, lam_g0=lam_g0, lam_x0=lam_x0, **bounds)
        except RuntimeError:
            return MPCSolution(u0, math.inf, 0, False, lam_g0, lam_x0)
        stats = self._nlp.stats()
        u = np.asarray(res["x"], dtype=float).ravel()
        g = np.asarray(res["g"], dtype=float).ravel()
        ok = bool(stats.get("success", False)) and float(np.max(np.abs(g))) <= pr.q_max + self.settings.feasibility_tol
        return MPCSolution(
            u,
            float(res["f"]),
            int(stats.get("iter_count", 0)),
            ok,
            np.asarray(res["lam_g"], dtype=float).ravel(),
            np.asarray(res["lam_x"], dtype=float).ravel(),
        )


#: Compiled models of this process, by (serialised model, compiler flags): at most this many.
COMPILED_CACHE_SIZE = 16
_COMPILED: dict[tuple[str, tuple[str, ...]], ca.Function] = {}


def _compile(fn: ca.Function, inputs, outputs, flags) -> tuple[ca.Function, bool]:
    """``fn`` compiled by the system C compiler through CasADi's JIT, or ``fn`` itself.

    A process compiles each model once: the compiled function is kept under the model's
    serialisation (its whole expression graph, so horizon, weights, paths' parameters and
    prediction model all enter the key) and the flags, and the next agent with the same
    model reuses it (an evaluation grid builds one agent per episode).  Each agent binds
    its own buffers (:func:`_bind`), so agents sharing a compiled function do not share
    state.  The least recently used entry goes when :data:`COMPILED_CACHE_SIZE` are kept.
    """
    key = (fn.serialize(), tuple(flags))
    cached = _COMPILED.pop(key, None)
    if cached is not None:
        _COMPILED[key] = cached  # now the most recently used
        return cached, True
    compiled, ok = _jit(fn, inputs, outputs, flags)
    if ok:
        while len(_COMPILED) >= COMPILED_CACHE_SIZE:
            del _COMPILED[next(iter(_COMPILED))]
        _COMPILED[key] = compiled
    return compiled, ok


def _jit(fn: ca.Function, inputs, outputs, flags) -> tuple[ca.Function, bool]:
    """One compilation of ``fn`` (:func:`_compile`), or ``fn`` when there is no compiler.

    :func:`agents.jit.compile_function` compiles ``fn`` itself (``inputs`` and ``outputs``
    are its own).  Only a missing or failing compiler falls back to CasADi's virtual
    machine (slower but equivalent); an interrupted compilation raises, never falls back.
    """
    try:
        return compile_function(fn, flags), True
    except NoCompiler as exc:
        warnings.warn(f"MPC model compilation failed, using CasADi's virtual machine: {exc}", stacklevel=3)
        return fn, False


# --------------------------------------------------------------------------------------
# Agent
# --------------------------------------------------------------------------------------


def read_state(info: dict[str, Any]) -> tuple[np.ndarray, float]:
    """The state (x, y, theta, s) and the largest feasible u_R from an env's ``info``.

    Raises:
        ValueError: naming the key, if ``pose`` is missing, not three finite numbers, ``s``
            is missing or not a finite number, or ``max_feasible_speed`` is missing or not a
            positive finite number.
    """
    if "pose" not in info:
        raise ValueError("info['pose'] is missing: the MPC needs the pose (x, y, theta)")
    try:
        pose = np.asarray(info["pose"], dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"info['pose'] must be three numbers (x, y, theta), got {info['pose']!r}") from None
    if pose.shape != (3,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"info['pose'] must be three finite numbers (x, y, theta), got {info['pose']!r}")
    state = np.empty(4)
    state[:3] = pose
    state[3] = _finite_number(info, "s", "the arc length s in m")
    u_feasible = _finite_number(info, "max_feasible_speed", "the largest feasible u_R in m/s")
    if not u_feasible > 0:
        raise ValueError(f"info['max_feasible_speed'] must be a positive speed in m/s, got {u_feasible!r}")
    return state, u_feasible


def _finite_number(info: dict[str, Any], key: str, meaning: str) -> float:
    if key not in info:
        raise ValueError(f"info[{key!r}] is missing: the MPC needs {meaning}")
    value = info[key]
    if not (is_number(value) or (isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iuf")):
        raise ValueError(f"info[{key!r}] must be a finite number ({meaning}), got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"info[{key!r}] must be a finite number ({meaning}), got {value!r}")
    return number


class MPCAgent:
    """The paper's MPC (Section 4.1): chooses u_R in m/s by solving Eq. 11-12 every step.

    Build it with :meth:`from_env`; then ``reset()`` per episode and ``act(observation, info)``
    per step.  It reads the pose, s and largest feasible u_R from ``info`` and the model from
    ``env.unwrapped.config`` and the path (``info["path"]`` at reset, which changes on
    ``path="random"``: the solver is rebuilt, or taken from a cache, when it does).
    """

    def __init__(self, env, settings: MPCSettings | None = None) -> None:
        if settings is not None and not isinstance(settings, MPCSettings):
            raise ValueError(f"settings must be an MPCSettings (checked when built), got {settings!r}")
        self.settings = MPCSettings() if settings is None else settings
        self._env = env.unwrapped
        cfg = self._env.config
        self.u_ref = float(cfg.u_ref)
        progress = self.settings.progress_speed
        self._progress_speed = 0.5 * self.u_ref if progress is None else float(progress)
        u_max = cfg.u_max if self.settings.u_max is None else self.settings.u_max
        if self.settings.u_min > u_max:
            raise ValueError(f"MPCSettings.u_min ({self.settings.u_min}) exceeds u_max ({u_max})")
        self._models: dict[int, tuple[Any, _Model]] = {}
        self._model: _Model | None = None
        self._path = None
        self.last_solution: MPCSolution | None = None
        self.reset()

    @classmethod
    def from_env(cls, env, horizon: int = 15, **settings) -> MPCAgent:
        """An MPC for ``env`` (wrapped or not) with horizon N = ``horizon`` steps.

        Args:
            env: the ``OMRPathFollow-v0`` env (wrapped or not); its config fixes the model.
            horizon: N, steps.
            **settings: other :class:`MPCSettings` fields.

        Raises:
            ValueError: for an unknown or out-of-range setting.
        """
        valid = {f.name for f in fields(MPCSettings)}
        unknown = set(settings) - valid
        if unknown:
            raise ValueError(f"unknown MPC settings {sorted(unknown)}; valid: {sorted(valid)}")
        return cls(env, MPCSettings(horizon=horizon, **settings))

    @property
    def horizon(self) -> int:
        """N, the prediction and control horizon in steps."""
        return int(self.settings.horizon)

    @property
    def n_inputs(self) -> int:
        """The number of inputs the solver chooses (N; fewer when commands are in flight)."""
        return self.horizon

    def reset(self) -> None:
        """Forget the warm start and clear the episode statistics."""
        N = self.n_inputs
        self._warm: np.ndarray | None = None
        self._lam_g, self._lam_x = np.zeros(3 * N), np.zeros(N)
        self._solve_ms: list[float] = []
        self._solve_cpu_ms: list[float] = []  # CPU time of this thread: without time lost to preemption
        self._iterations: list[int] = []
        self._failures = 0
        self._progress_steps = 0
        self._steps = 0

    # ---------------------------------------------------------------- model cache
    def _use_path(self, path) -> _Model:
        if path is self._path and self._model is not None:
            return self._model
        entry = self._models.get(id(path))
        if entry is None or entry[0] is not path:
            model = _Model(_problem_for_env(self._env, self.settings, path), self.settings)
            if len(self._models) >= 8:  # path="random" draws a new curve every reset
                self._models.pop(next(iter(self._models)))
            self._models[id(path)] = (path, model)
        else:
            model = entry[1]
        if path is not self._path:
            self._warm = None
        self._path, self._model = path, model
        return model

    @property
    def model(self) -> _Model:
        """The current path's model (built on first use)."""
        return self._use_path(self._path if self._path is not None else self._env.path)

    # ---------------------------------------------------------------- acting
    def act(self, observation: np.ndarray, info: dict[str, Any]) -> float:
        """u_R in m/s for the state the env reported in ``info``.

        Args:
            observation: the env's observation (unused: the MPC reads the state from ``info``).
            info: the env's info with ``"pose"`` (x, y, theta), ``"s"``, ``"max_feasible_speed"``
                and, after a reset, ``"path"``.

        Returns:
            The first optimal input, limited by :func:`omr_gym.guard.guard_speed` so that the
            commanded wheels stay within q_max also after a cast to float32; the guarded safe
            speed min(u_ref, largest feasible u_R) if the solver fails (counted in ``stats()``).

        Raises:
            ValueError: if ``pose``, ``s`` or ``max_feasible_speed`` is missing or malformed
                (the message names the key).
        """
        state, u_feasible = read_state(info)
        path = info.get("path")
        model = self._use_path(path if path is not None else (self._path or self._env.path))
        safe = min(self.u_ref, u_feasible, model.problem.u_max)
        floor = float(guard_speed(min(self._progress_speed, model.problem.u_max), u_feasible, MATH))
        self._steps += 1
        sol = self._timed_solve(model, state, safe, floor)
        u = self._accept(sol, safe, floor, model.problem.u_max)
        # Last guard: the wheel limit at the current state in closed form, with the float32 margin.
        return float(guard_speed(u, u_feasible, MATH))

    def _accept(self, sol: MPCSolution | None, safe: float, floor: float, u_max: float) -> float:
        """The input to send from a solve (``safe`` if it failed); shifts the warm start."""
        self.last_solution = sol
        if sol is None or not sol.success or not np.all(np.isfinite(sol.u)):
            self._failures += 1
            self._warm = None
            self._lam_g[:], self._lam_x[:] = 0.0, 0.0
            return safe
        # Shift for the next solve: drop the first input, repeat the last (primal and dual).
        self._warm = np.concatenate([sol.u[1:], sol.u[-1:]])
        self._lam_g = np.concatenate([sol.lam_g[3:], sol.lam_g[-3:]])
        self._lam_x = np.concatenate([sol.lam_x[1:], sol.lam_x[-1:]])
        u = min(max(float(sol.u[0]), 0.0), u_max)
        self._progress_steps += bool(floor > 0.0 and u <= floor * (1.0 + 1e-9))
        return u

    def _timed_solve(self, model: _Model, state: np.ndarray, safe: float, floor: float) -> MPCSolution | None:
        """The solve from the warm start (or the safe speed), timed; None if CasADi raised."""
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            sol = model.solve(state, self._initial_guess(safe), self._lam_g, self._lam_x, floor)
        except RuntimeError as exc:  # CasADi reports a failed evaluation or solver as RuntimeError
            warnings.warn(f"MPC solve failed ({exc}); using the safe speed", stacklevel=3)
            return None
        self._solve_ms.append(1e3 * (time.perf_counter() - t0))
        self._solve_cpu_ms.append(1e3 * (time.thread_time() - c0))
        self._iterations.append(sol.iterations)
        return sol

    def _initial_guess(self, safe: float) -> np.ndarray:
        if self._warm is not None:
            return self._warm
        return np.full(self.n_inputs, max(safe, 0.0))

    def solve(self, pose, s: float, u0=None) -> MPCSolution:
        """Solve the NLP once, without touching the warm start or the statistics.

        Args:
            pose: (x, y, theta) in m, m, rad.
            s: the virtual vehicle's arc length in m.
            u0: initial guess (N,) in m/s; None starts from u_ref.

        Returns:
            The solution (inputs, cost, iterations, success, multipliers).
        """
        model = self.model
        N = self.horizon
        guess = np.full(N, self.u_ref) if u0 is None else np.asarray(u0, dtype=float).ravel()
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        return model.solve(state, guess, np.zeros(3 * N), np.zeros(N))

    def predict(self, pose, s: float, u_sequence) -> dict[str, np.ndarray]:
        """The model's prediction for inputs ``u_sequence`` (N,) in m/s from (pose, s).

        Args:
            pose: (x, y, theta) in m, m, rad.
            s: the virtual vehicle's arc length in m.
            u_sequence: N inputs u_R in m/s.

        Returns:
            ``states`` (N+1, 4) = (x, y, theta, s), ``errors`` (N+1, 3) = (x_e, y_e, theta_e)
            and ``wheel_speeds`` (N, 3), the commanded wheel speeds in m/s.

        Raises:
            ValueError: if ``u_sequence`` does not have N entries.
        """
        u = np.asarray(u_sequence, dtype=float).ravel()
        if u.shape != (self.horizon,):
            raise ValueError(f"u_sequence must have the horizon's length {self.horizon}, got shape {u.shape}")
        state = np.array([*np.asarray(pose, dtype=float), float(s)])
        states, errors, wheels = self.model.rollout(u, state)
        return {"states": np.array(states).T, "errors": np.array(errors).T, "wheel_speeds": np.array(wheels).T}

    @property
    def solve_times_ms(self) -> np.ndarray:
        """This episode's solve times in ms, one per step (model building excluded)."""
        return np.array(self._solve_ms, dtype=float)

    def stats(self) -> dict[str, float]:
        """Episode statistics since the last :meth:`reset`.

        Returns:
            Solve times in ms (wall-clock median, p99, max, mean, and the median and p99 of
            the thread's CPU time, which leave out time lost to other processes; NaN before the
            first solve), mean and
            largest SQP iterations, ``failures`` (steps answered with the safe speed),
            ``progress_bound_steps`` (steps whose input sat on the progress bound: the horizon
            alone would have gone slower, or stopped) and ``steps``.
        """
        t = np.asarray(self._solve_ms, dtype=float)
        cpu = np.asarray(self._solve_cpu_ms, dtype=float)
        it = np.asarray(self._iterations, dtype=float)
        nan = float("nan")
        return {
            "solve_ms_median": float(np.median(t)) if t.size else nan,
            "solve_ms_p99": float(np.percentile(t, 99)) if t.size else nan,
            "solve_ms_max": float(np.max(t)) if t.size else nan,
            "solve_ms_mean": float(np.mean(t)) if t.size else nan,
            "solve_cpu_ms_median": float(np.median(cpu)) if cpu.size else nan,
            "solve_cpu_ms_p99": float(np.percentile(cpu, 99)) if cpu.size else nan,
            "iterations_mean": float(np.mean(it)) if it.size else nan,
            "iterations_max": float(np.max(it)) if it.size else nan,
            "failures": int(self._failures),
            "progress_bound_steps": int(self._progress_steps),
            "steps": int(self._steps),
        }

    def with_settings(self, **changes) -> MPCAgent:
        """A new agent for the same env with some settings changed.

        Args:
            **changes: :class:`MPCSettings` fields and their new values.
        """
        return MPCAgent(self._env, replace(self.settings, **changes))
