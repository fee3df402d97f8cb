"""The solvers of the MPC's NLP: a Gauss-Newton SQP with DAQP, and CasADi's ``nlpsol`` references.

:class:`MPCSolver` is built once per path (and prediction model) and then only evaluated.

``"sqp"`` (default)
    A Gauss-Newton SQP.  One CasADi function returns the residuals sqrt(Q) x_k and those
    of V_f, their Jacobian, the wheel constraints and their Jacobian, and the QP's Hessian,
    gradient and bounds, written straight into DAQP's input buffers (sensitivities by
    the chain rule through the per-step Jacobians, so the graph stays linear in N instead of
    expanding the path's Fourier series once per input); DAQP solves each dense QP.  Both are
    called through CasADi's buffer interface (no conversion per call) and the function is
    compiled with the system C compiler when ``jit`` is set (:func:`agents.jit.compile_cached`).
    Steps are globalised by an l1 merit line search; it stops when a full step is below ``tol``.
``"ipopt"``, ``"sqpmethod"``
    CasADi's ``nlpsol`` on the same NLP written plainly in MX (:func:`agents.mpc_model.reference_nlp`;
    a reference and a fallback for machines without a C compiler; much slower).

A solve that fails (iteration limit, infeasible QP, stalled line search, a point that breaks
the wheel limit) returns ``success=False``; the agent (:mod:`agents.mpc`) then sends the safe
speed.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from agents.jit import compile_cached
from agents.mpc_model import NOMINAL, HorizonExpressions, Problem, Structure, horizon_expressions, reference_nlp
from agents.mpc_settings import MPCSettings

__all__ = ["MPCSolution", "MPCSolver"]

#: Relative slack in the merit line search's Armijo test (round-off of the cost near optimum).
_ARMIJO = 1e-4


class MPCSolution(NamedTuple):
    """One solve: the input sequence u (N,) in m/s, the optimal cost, iterations, success."""

    u: np.ndarray
    cost: float
    iterations: int
    success: bool
    lam_g: np.ndarray  # (3N,) multipliers of the wheel constraints
    lam_x: np.ndarray  # (N,) multipliers of the bounds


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


def _sqp_outputs(problem: Problem, ex: HorizonExpressions, q_max: Any = None) -> dict[str, Any]:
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


class MPCSolver:
    """The horizon's model and solver for one path, built once and then only evaluated.

    ``structure`` is the prediction model's shape (:class:`Structure`; the paper's robot by
    default, :mod:`agents.mpc_plant` passes a plant's), whose ``q_max_index`` is the entry of
    the parameter vector that holds the wheel limit (None: the problem's fixed ``q_max``).
    """

    def __init__(self, problem: Problem, settings: MPCSettings, structure: Structure = NOMINAL) -> None:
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
            model, self.jit = compile_cached(model, self.settings.jit_flags)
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
