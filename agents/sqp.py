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
    Where Gauss-Newton converges slowly (large residuals, as on circles of a few cm radius),
    the QP takes the exact Hessian of the Lagrangian, convexified on the active constraints
    (:meth:`MPCSolver._solve_exact_qp`), and a full step is extended while the merit falls.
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
from agents.mpc_model import (
    NOMINAL,
    HorizonExpressions,
    Problem,
    Structure,
    horizon_expressions,
    lagrangian_hessian,
    reference_nlp,
)
from agents.mpc_settings import MPCSettings

__all__ = ["MPCSolution", "MPCSolver"]

#: Relative slack in the merit line search's Armijo test (round-off of the cost near optimum).
_ARMIJO = 1e-4
#: Gauss-Newton iterations after which a solve that has not converged takes the exact Hessian.
GN_ITERATIONS = 8
#: A full Gauss-Newton step longer than this fraction of the previous one is slow convergence:
#: the solve takes the exact Hessian from the next iteration.
GN_CONTRACTION = 0.5
#: The penalty on the active constraints that convexifies the exact Hessian grows by factors
#: of 10 up to 10**LARGEST_PENALTY units; beyond, the iteration stays Gauss-Newton.
LARGEST_PENALTY = 6
#: QPs per iteration with the exact Hessian while the active set it assumed changes.
ACTIVE_SET_PASSES = 3
#: Where the exact Hessian has negative curvature along the active constraints, its
#: difference from Gauss-Newton's is scaled by 1/2, 1/4, ... down to this factor.
SMALLEST_CORRECTION = 1.0 / 64.0
#: The longest step, in units of the QP's step, that :meth:`MPCSolver._extrapolate` tries.
LONGEST_STEP = 64.0


class MPCSolution(NamedTuple):
    """One solve: the input sequence u (N,) in m/s, the optimal cost, iterations, success."""

    u: np.ndarray
    cost: float
    iterations: int
    success: bool
    lam_g: np.ndarray  # (3N,) multipliers of the wheel constraints
    lam_x: np.ndarray  # (N,) multipliers of the bounds
    exact_hessian: bool = False  # whether the solve took the exact Hessian (slow Gauss-Newton)


def _positive_definite(matrix: np.ndarray) -> bool:
    """Whether the symmetric ``matrix`` has a Cholesky factor."""
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        return False
    return True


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
        self._structure = structure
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
        self.h = arrays["h"].reshape(N, N)  # symmetric: the storage order does not matter
        self._build_qp(N, arrays, n_c)
        self._ex, self._sym = ex, sym  # for the exact Hessian, built when a solve first needs it
        self._hessian: tuple[Any, Any, np.ndarray] | None = None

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

    def _build_hessian(self) -> tuple[Any, Any, np.ndarray]:
        """The exact Hessian of the Lagrangian at (u, lam_a) as a function bound to the buffers.

        Built on first use (a path where Gauss-Newton always converges fast never pays for
        it), run on CasADi's virtual machine: it compiles slowly and runs rarely.
        """
        ex, sym = self._ex, self._sym
        N = ex.u.numel()
        lam, hessian = lagrangian_hessian(self.problem, ex, sym, self._structure)
        exact = hessian + (2.0 * self.problem.R + 1e-12) * ca.DM.eye(N)  # as in the Gauss-Newton "h"
        fn = ca.Function("omr_mpc_hessian", [ex.u, ex.p, lam], [exact])
        buf, trigger, (out,) = _bind(fn, [self.u, self.p, self.lam_a])
        return buf, trigger, out.reshape(N, N)

    def _solve_exact_qp(self) -> float:
        """The QP step with the exact Hessian at the last evaluated point; returns max |d| (see :meth:`_solve_qp`).

        The Gauss-Newton Hessian H_GN leaves out the curvature of the residuals and of the
        wheel rows (weighted by the last QP's multipliers); the exact Hessian H is
        indefinite far from the path, but at a local minimum it is positive on the steps
        that keep the active constraints, which is all that matters there.  So the QP takes
        H + rho (A^T A + E^T E), A the wheel rows and E the bounds taken as active, with the
        smallest rho in 0, 1, 10, ... (in units of H's largest diagonal entry over the rows'
        largest squared norm) that leaves every eigenvalue above R (DAQP needs a positive
        definite Hessian, and a step must descend the merit).  On the active constraints the
        added term is a constant (A d and E d are fixed there), so the step is the exact
        Hessian's when the rows taken as active are the QP's active set: they start as the
        last QP's, and while the QP's active set differs, the QP is solved again with it
        (at most :data:`ACTIVE_SET_PASSES` times).  The multipliers are then those of the QP
        without the penalty.  If no rho up to 10**:data:`LARGEST_PENALTY` units gives a
        positive definite Hessian, the step is Gauss-Newton's.
        """
        if self._hessian is None:
            self._hessian = self._build_hessian()
        _, trigger, exact = self._hessian
        trigger()  # at (u, lam_a): the last evaluated point and the last QP's multipliers
        gauss_newton = self.h.copy()
        active, bounds = self.lam_a != 0.0, self.lam_xq != 0.0
        d_max = math.nan
        for _ in range(ACTIVE_SET_PASSES):
            rho = self._convexify(exact, gauss_newton, active, bounds)
            if rho is None:
                self.h[:] = gauss_newton
                return self._solve_qp()
            d_max = self._solve_qp()
            if not rho or not d_max <= math.inf:
                return d_max
            same = np.array_equal(self.lam_a != 0.0, active) and np.array_equal(self.lam_xq != 0.0, bounds)
            if same:
                break
            active, bounds = self.lam_a != 0.0, self.lam_xq != 0.0
        # (H + rho P) d + g + A^T lam' + lam_x' = 0: without the penalty lam = lam' + rho P d on the rows taken
        self.lam_a[active] += rho * (self.jc[active] @ self.d)
        self.lam_xq[bounds] += rho * self.d[bounds]
        return d_max

    def _convexify(
        self, exact: np.ndarray, gauss_newton: np.ndarray, active: np.ndarray, bounds: np.ndarray
    ) -> float | None:
        """Put a positive definite Hessian near ``exact`` into the QP (:meth:`_solve_exact_qp`); rho, or None.

        H_GN + tau (H - H_GN) + rho (A^T A + E^T E) with the largest tau in 1, 1/2, ... down
        to :data:`SMALLEST_CORRECTION` for which some rho works (negative curvature along
        the active constraints, where no rho helps, is kept as far as H_GN allows) and the
        smallest such rho.
        """
        rows = self.jc[active]
        normal = rows.T @ rows
        normal[bounds, bounds] += 1.0
        unit = float(np.max(np.abs(np.diag(exact)))) / max(float(np.max(np.diag(normal), initial=0.0)), 1e-12)
        penalties = [0.0]
        if rows.size or bounds.any():  # else a penalty cannot help
            penalties += [unit * 10.0**k for k in range(LARGEST_PENALTY + 1)]
        shift = self.problem.R * np.eye(len(exact))
        tau = 1.0
        while tau >= SMALLEST_CORRECTION:
            model = gauss_newton + tau * (exact - gauss_newton) - shift
            if _positive_definite(model + penalties[-1] * normal):  # the penalty only adds curvature
                rho = next(r for r in penalties if _positive_definite(model + r * normal))
                self.h[:] = model + shift + rho * normal
                return rho
            tau *= 0.5
        return None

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

    def _extrapolate(
        self, u: np.ndarray, d: np.ndarray, cost: float, viol: float, nu: float
    ) -> tuple[float, float, float]:
        """Longer steps u + alpha d, alpha = 2, 4, ..., while the l1 merit keeps falling: (alpha, cost, violation).

        For a full step (alpha = 1) that the line search accepted with the exact Hessian
        convexified (:meth:`_solve_exact_qp`): there the model's curvature is larger than the
        problem's, the full step falls short, and without this the SQP crawls along the
        valley (0.2 mm/s per iteration on a 3 cm circle) until the iteration limit.  alpha
        stays at most :data:`LONGEST_STEP` and within the bounds (u_min, u_max and the
        progress bound on u_0).  The model function's buffers hold the returned point.
        """
        pr = self.problem
        lower = np.full(len(u), pr.u_min)
        lower[0] = max(lower[0], self._floor)
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(d < 0.0, (lower - u) / d, np.where(d > 0.0, (pr.u_max - u) / d, math.inf))
        largest = min(LONGEST_STEP, float(np.min(room)))
        alpha, best = 1.0, cost + nu * viol
        while 2.0 * alpha <= largest:
            t_cost, t_viol = self._evaluate(u + 2.0 * alpha * d)
            if not t_cost + nu * t_viol < best:
                break
            alpha, cost, viol, best = 2.0 * alpha, t_cost, t_viol, t_cost + nu * t_viol
        else:
            return alpha, cost, viol  # the last evaluation is the accepted point
        self._evaluate(u + alpha * d)  # the buffers hold the rejected trial
        return alpha, cost, viol

    def solve(
        self, state: np.ndarray, u0: np.ndarray, lam_g0: np.ndarray, lam_x0: np.ndarray, floor: float = 0.0
    ) -> MPCSolution:
        """Solve the NLP at ``state`` = (x, y, theta, s) from the guess ``u0`` and multipliers.

        The first input is bounded below by ``floor`` (m/s, at most the largest feasible
        u_R at ``state``).  The iterations are Gauss-Newton until it converges slowly (more
        than :data:`GN_ITERATIONS` iterations, a full step longer than
        :data:`GN_CONTRACTION` times the previous one, a step the line search shortened, or a
        line search that failed); from then on the QP takes the exact Hessian of the
        Lagrangian (:meth:`_solve_exact_qp`), which converges quadratically near the
        solution.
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
        exact, d_previous = False, math.inf
        for it in range(1, st.max_iter + 1):
            if not math.isfinite(cost):
                d_max = math.nan
            else:
                d_max = self._solve_exact_qp() if exact else self._solve_qp()
            if not d_max <= math.inf:
                return MPCSolution(u, cost, it, False, lam_g0, lam_x0, exact)
            if d_max <= st.tol and self._merit[2] <= self.q_max + st.feasibility_tol:
                return MPCSolution(u, cost, it, True, lam_a.copy(), self.lam_xq.copy(), exact)  # converged at u
            nu = max(nu, 1.1 * float(np.max(np.abs(lam_a))))
            step = self._line_search(u, d, cost + nu * viol, float(self.g @ d) - nu * viol, nu)
            if step is None:
                if exact:
                    return MPCSolution(u, cost, it, False, lam_a.copy(), self.lam_xq.copy(), exact)
                exact = True  # the model function's buffers hold the last trial: evaluate u again
                cost, viol = self._evaluate(u)
                continue
            alpha, cost, viol = step
            if exact and alpha == 1.0:
                alpha, cost, viol = self._extrapolate(u, d, cost, viol, nu)
            u = u + alpha * d
            if alpha * d_max <= st.tol and self._merit[2] <= self.q_max + st.feasibility_tol:
                return MPCSolution(u, cost, it, True, lam_a.copy(), self.lam_xq.copy(), exact)
            exact = exact or alpha < 1.0 or it >= GN_ITERATIONS or d_max > GN_CONTRACTION * d_previous
            d_previous = d_max
        return MPCSolution(u, cost, st.max_iter, False, lam_a.copy(), self.lam_xq.copy(), exact)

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
