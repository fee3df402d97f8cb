"""The MPC's prediction model and its NLP (Section 4.1, Eq. 11-12 of the paper).

For the current pose and arc length the MPC solves

    min_u   sum_{k=1..N} x_k^T Q x_k + R (u_{k-1} - u_ref)^2 + V_f(x_N)
    s.t.    z_{k+1} = closed_loop_step(z_k, u_k)              (the env's own step, no saturation)
            |u_k g_i(z_k)| <= q_max, i = 1, 2, 3, k = 0..N-1   (commanded wheel speeds, Eq. 4 and 9)
            u_min <= u_k <= u_max
            u_0 >= min(progress_speed, (1 - GUARD_MARGIN) u_feasible(z_0))

with z = (x, y, theta, s), x_k = (x_e, y_e, theta_e) at z_k (Eq. 7) and T_p = T_C = N steps.
The cost takes the errors at the states 1..N *after* each input: the error at z_0 does not
depend on the inputs, so it would only shift the cost.  The wheel constraint is imposed at the
sampling instants 0..N-1; the law is held over each step, so it bounds the wheels over the
whole step (omr_gym.dynamics).

This module holds what fixes that problem (:class:`Problem`, :func:`problem_for_env`), the
terminal cost V_f (:func:`terminal_residuals`), the shape of the prediction
(:class:`Structure`), the horizon's rollout on CasADi symbols with its sensitivities
(:func:`horizon_expressions`, for the SQP of :mod:`agents.sqp`) and the same NLP written
plainly for CasADi's ``nlpsol`` (:func:`reference_nlp`).  The prediction is
:func:`omr_gym.dynamics.evaluate_law` and :func:`omr_gym.dynamics.advance` evaluated on CasADi
symbols, the functions the simulator runs on floats, so a predicted trajectory equals the
simulated one (tests/test_mpc.py checks it to 1e-9).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from agents.mpc_settings import MPCSettings
from omr_gym.backend import casadi_ops
from omr_gym.cost import stage_cost
from omr_gym.dynamics import Drive, State, advance, evaluate_law

__all__ = [
    "NOMINAL",
    "HorizonExpressions",
    "Problem",
    "Structure",
    "Symbolic",
    "horizon_expressions",
    "lagrangian_hessian",
    "problem_for_env",
    "reference_nlp",
    "terminal_residuals",
]


class Problem(NamedTuple):
    """What fixes one NLP: model (path, robot, gains, dt, integrator) and cost/bounds.

    Attributes:
        path: the reference path (``env.unwrapped.path`` or ``info["path"]``).
        config: the env's ``EnvConfig`` (robot, gains, Delta, integrator).
        horizon: N, steps.
        Q: the state weights for (x_e, y_e, theta_e).
        R: the weight of (u_R - u_ref)^2.
        u_ref: the reference speed, m/s.
        u_min: lower bound on u_R, m/s.
        u_max: upper bound on u_R, m/s.
        q_max: the wheel limit, m/s.
        terminal_weight: the factor w on the terminal cost V_f.
    """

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


def terminal_residuals(x_e: Any, y_e: Any, theta_e: Any, problem: Problem, xp: Any = ca) -> list[Any]:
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


def _stage_expressions(problem: Problem, structure: Structure, z: Any, u: Any, c: Any) -> tuple[Any, Any, Any]:
    """One step of the closed loop at (z, u): errors at z, wheel speeds per unit u_R at z, next z.

    ``c`` = (c_1, c_2, c_3, L_w), the traction and wheel distance of a plant-aware model
    (None for the paper's robot).  No saturation: the wheel constraint keeps the commanded
    speeds within the limit.
    """
    cfg = problem.config
    xp = casadi_ops()
    state = State(z[0], z[1], z[2], z[3])
    ev: Any = evaluate_law(state, problem.path, cfg, xp)
    drive = None
    if structure.plant:
        motor = (z[4], z[5], z[6]) if structure.lag is not None else (0.0, 0.0, 0.0)
        drive = Drive(motor, structure.lag, 1.0, (c[0], c[1], c[2]), c[3])
    moved = advance(state, u, ev.law, cfg, None, drive, xp)
    e = ca.vertcat(ev.x_e, ev.y_e, ev.theta_e)
    g = ca.vertcat(ev.law.q1, ev.law.q2, ev.law.q3)
    nxt = [moved.x, moved.y, moved.theta, moved.s]
    if structure.lag is not None:
        nxt += list(moved.motor)
    return e, g, ca.vertcat(*nxt)


def _stage_function(problem: Problem, structure: Structure, sym: Any) -> ca.Function:
    """One step of the closed loop on symbols, with its Jacobians: the env's own step.

    (z, u[, c]) -> (x_e, y_e, theta_e) at z, wheel speeds per unit u_R at z, next z, and
    d errors / dz, d wheels / dz, d next / dz, d next / du, where c = (c_1, c_2, c_3, L_w)
    (traction and wheel distance) for a plant-aware model (:func:`_stage_expressions`).
    """
    z, u = sym.sym("z", structure.n_state), sym.sym("u")
    inputs = [z, u]
    c = None
    if structure.plant:
        c = sym.sym("c", 4)
        inputs.append(c)
    e, g, z_next = _stage_expressions(problem, structure, z, u, c)
    return ca.Function(
        "omr_stage",
        inputs,
        [e, g, z_next, ca.jacobian(e, z), ca.jacobian(g, z), ca.jacobian(z_next, z), ca.jacobian(z_next, u)],
    )


def _stage_hessian_function(problem: Problem, structure: Structure, sym: Any) -> ca.Function:
    """The second derivatives of one step, for the exact Hessian of the horizon's Lagrangian.

    (w = (z, u)[, c], lambda (3), mu (n_state), a, b) -> (d h / dz, d^2 h / dw^2) of the
    stage's Hamiltonian

        h = a |sqrt(Q) x(z)|^2 + b V_f(x(z)) + lambda^T u g(z) + mu^T f(z, u)

    (tracking cost if a = 1, terminal cost if b = 1, the wheel rows weighted by their
    multipliers, the next state weighted by its costate mu).  d h / dz is this step's costate.
    """
    nz = structure.n_state
    w = sym.sym("w", nz + 1)
    inputs = [w]
    c = None
    if structure.plant:
        c = sym.sym("c", 4)
        inputs.append(c)
    lam, mu, a, b = sym.sym("lam", 3), sym.sym("mu", nz), sym.sym("a"), sym.sym("b")
    e, g, z_next = _stage_expressions(problem, structure, w[0:nz], w[nz], c)
    sqrt_q = ca.diag(ca.DM(np.sqrt(problem.Q)))
    tracking = ca.sumsqr(sqrt_q @ e)
    terminal = ca.sumsqr(ca.vertcat(*terminal_residuals(e[0], e[1], e[2], problem)))
    h = a * tracking + b * terminal + ca.dot(lam, w[nz] * g) + ca.dot(mu, z_next)
    hess, grad = ca.hessian(h, w)
    return ca.Function("omr_stage_hessian", [*inputs, lam, mu, a, b], [grad[0:nz], hess])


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
        steps: (z_k, u_k, d (z_k, u_k) / du) of the steps k = d..N, which the inputs reach
            (for :func:`lagrangian_hessian`).
        constants: the stage function's constant arguments (the plant's traction and L_w).
    """

    u: Symbolic
    p: Symbolic
    residuals: Symbolic
    residual_jacobian: Symbolic
    wheels: Symbolic
    wheel_jacobian: Symbolic
    states: Symbolic
    errors: Symbolic
    steps: list[tuple[Symbolic, Symbolic, Symbolic]]
    constants: list[Symbolic]

    @classmethod
    def stack(cls, u: Symbolic, p: Symbolic, steps: list, constants: list, *rows: list) -> HorizonExpressions:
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
            steps,
            constants,
        )


def _terminal_function(problem: Problem, sym: Any) -> ca.Function:
    """The function e = (x_e, y_e, theta_e) -> terminal residuals and their Jacobian d/de (3, 3)."""
    e = sym.sym("e", 3)
    t = ca.vertcat(*terminal_residuals(e[0], e[1], e[2], problem))
    return ca.Function("omr_terminal", [e], [t, ca.jacobian(t, e)])


def horizon_expressions(problem: Problem, sym: Any, structure: Structure = NOMINAL) -> HorizonExpressions:
    """Rollout over the horizon with sensitivities d z_k / d u by the chain rule.

    Steps 0..d-1 take the commands in flight (parameters), steps d..N-1 the N - d inputs; the
    wheel rows are those of the chosen inputs; the cost has the errors at z_1..z_N and the
    terminal cost.  The per-step Jacobians of one stage function are chained
    (Z_{k+1} = A_k Z_k + B_k e_k^T), so the graph grows linearly in N instead of expanding
    the path once per input.  The exact Hessian of the Lagrangian comes from a backward pass
    over the same steps (:func:`lagrangian_hessian`).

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
    steps = []  # (z_k, u_k, d (z_k, u_k) / du) of the steps the inputs reach, for the Hessian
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
            steps.append((z, u_k, ca.vertcat(Z, ca.DM.zeros(1, n))))
            break
        if k >= d:
            unit = ca.DM.zeros(1, n)
            unit[k - d] = 1.0
            wheels.append(u_k * g_k)
            jac_wheels.append(u_k * (dg @ Z) + g_k @ unit)  # d(u_k g(z_k)) / du
            steps.append((z, u_k, ca.vertcat(Z, unit)))
            Z = A @ Z + B @ unit
        z = z_next
        states.append(z)
    return HorizonExpressions.stack(u, p, steps, constants, res, jac_res, wheels, jac_wheels, states, errors)


def lagrangian_hessian(
    problem: Problem, ex: HorizonExpressions, sym: Any, structure: Structure = NOMINAL
) -> tuple[Symbolic, Symbolic]:
    """The exact Hessian d^2 / du^2 of the squared residuals plus lam^T wheels, by a backward pass.

    What the Gauss-Newton Hessian 2 J_r^T J_r leaves out is the curvature of the residuals
    and of the wheel rows.  For a sum of stage terms phi_k(z_k, u_k) along
    z_{k+1} = f(z_k, u_k), the Hessian with respect to the inputs is
    sum_k W_k^T (d^2 / dw^2)(phi_k + mu_{k+1}^T f) W_k, with W_k = d (z_k, u_k) / du and the
    costates mu_k = d phi_k / dz + A_k^T mu_{k+1}, mu_{N+1} = 0
    (:func:`_stage_hessian_function` gives both derivatives of one step), over the forward
    pass ``ex.steps`` of :func:`horizon_expressions`.

    Args:
        problem: the NLP's model and weights.
        ex: the horizon's expressions (:func:`horizon_expressions` with the same ``sym``
            and ``structure``).
        sym: ``ca.SX`` or ``ca.MX``.
        structure: the model's shape.

    Returns:
        (lam, H): the symbol of the wheel rows' multipliers (3 (N - d),) and the dense
        (N - d, N - d) Hessian.
    """
    N, d, nz = problem.horizon, structure.delay_steps, structure.n_state
    n = N - d
    lam = sym.sym("lam", 3 * n)
    stage_hessian = _stage_hessian_function(problem, structure, sym)
    mu = ca.DM.zeros(nz, 1)
    hessian = sym.zeros(n, n)
    for k in range(N, d - 1, -1):
        z_k, u_k, W = ex.steps[k - d]
        lam_k = lam[3 * (k - d) : 3 * (k - d) + 3] if k < N else ca.DM.zeros(3, 1)
        mu, M = stage_hessian(ca.vertcat(z_k, u_k), *ex.constants, lam_k, mu, float(k > 0), float(k == N))
        hessian += W.T @ M @ W
    return lam, ca.densify(hessian)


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
    if isinstance(problem_or_env, Problem):
        problem = problem_or_env
    else:
        settings = MPCSettings(horizon=horizon or 15, terminal_weight=terminal_weight)
        problem = problem_for_env(problem_or_env, settings, problem_or_env.unwrapped.path)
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


def problem_for_env(env, settings: MPCSettings, path) -> Problem:
    """The NLP of ``settings`` on ``env``'s robot (``env.unwrapped.config``) along ``path``.

    Args:
        env: the env (wrapped or not).
        settings: the MPC's settings; None weights and u_max take the env's config.
        path: the reference path.
    """
    cfg = env.unwrapped.config
    q = cfg.Q if settings.Q is None else settings.Q
    return Problem(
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
