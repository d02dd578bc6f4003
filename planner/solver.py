"""Projected Levenberg-Marquardt on the condensed Gauss-Newton Function, and CasADi's sqpmethod for comparison.

The choice is measured (notes/planner.md): one CasADi Function returning cost, gradient
and the condensed Gauss-Newton Hessian, called through a preallocated buffer, with the
box bounds handled by projection (free variables only in the damped Newton system),
beat every stock CasADi solver on this problem. `SqpReference` is the best stock one
(sqpmethod with a Gauss-Newton Hessian and qrqp), kept for the benchmark.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import SolverSettings
from .dynamics import STATE_DIM
from .residuals import ProblemFunctions, assemble_gauss_newton

#: Statuses of `ProjectedLevenbergMarquardt.solve`; the first two count as converged.
CONVERGED_GRADIENT = "converged_gradient"  #: projected gradient below tolerance
CONVERGED_COST = "converged_cost"  #: accepted step changed the cost by less than the tolerance
MAX_ITERATIONS = "max_iterations"
NO_DESCENT = "no_descent"  #: damping exceeded max_damping without a descent step
NON_FINITE = "non_finite"  #: cost, gradient or Hessian not finite at the start
CONVERGED_STATUSES = (CONVERGED_GRADIENT, CONVERGED_COST)

#: Nielsen's damping update: shrink by at most this factor after a good step.
MIN_DAMPING_SHRINK = 1.0 / 3.0
#: A variable within this of a bound counts as on the bound.
BOUND_SLACK = 1e-12


@dataclass
class SolveResult:
    controls: np.ndarray  #: [2T] flat (a_0, delta_0, ...)
    cost: float
    start_cost: float
    iterations: int
    status: str
    projected_gradient: float  #: infinity norm at the returned point
    solve_time_s: float

    @property
    def converged(self) -> bool:
        return self.status in CONVERGED_STATUSES


def projected_gradient(u: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """u - clip(u - g): zero exactly at a first-order point of the box-bounded problem."""
    return u - np.clip(u - g, lower, upper)


class ProjectedLevenbergMarquardt:
    """Box-bounded Levenberg-Marquardt over the flat control vector, with Nielsen's damping.

    Holds preallocated input/output buffers of the Gauss-Newton Function: build one per
    planner and call `solve` each step.
    """

    def __init__(self, problem: ProblemFunctions, lower: np.ndarray, upper: np.ndarray,
                 settings: SolverSettings) -> None:
        self.problem = problem
        self.settings = settings
        self.lower = np.asarray(lower, dtype=float)
        self.upper = np.asarray(upper, dtype=float)
        layout = problem.layout
        n, ns = layout.num_controls, STATE_DIM * layout.steps
        self._u = np.zeros(n)
        self._p = np.zeros(layout.size)
        # Outputs of gauss_newton_pieces, column-major as CasADi writes them.
        self._outputs = (np.zeros(1), np.zeros(ns), np.zeros(n), np.zeros((STATE_DIM, ns), order="F"),
                         np.zeros((ns, n), order="F"), np.zeros((n, n), order="F"), np.zeros((ns, n), order="F"))
        self._buffer, self._trigger = problem.gauss_newton_pieces.buffer()
        self._buffer.set_arg(0, memoryview(self._u))
        self._buffer.set_arg(1, memoryview(self._p))
        for i, out in enumerate(self._outputs):
            self._buffer.set_res(i, memoryview(out.reshape(-1, order="F")))
        self._cost_out = np.zeros(1)
        self._cost_buffer, self._cost_trigger = problem.cost.buffer()
        self._cost_buffer.set_arg(0, memoryview(self._u))
        self._cost_buffer.set_arg(1, memoryview(self._p))
        self._cost_buffer.set_res(0, memoryview(self._cost_out))
        self.evaluations = 0  #: Gauss-Newton evaluations since construction

    def evaluate(self, u: np.ndarray, params: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(cost, gradient [2T], Gauss-Newton Hessian [2T, 2T]) at u."""
        self._p[:] = params
        return self._evaluate(u)

    def cost(self, u: np.ndarray, params: np.ndarray) -> float:
        """1/2 ||r(u)||^2 through a preallocated buffer."""
        self._p[:] = params
        self._u[:] = u
        self._cost_trigger()
        return float(self._cost_out[0])

    def _evaluate(self, u: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        self._u[:] = u
        self._trigger()
        self.evaluations += 1
        cost, atr, btr, ata, atb, btb, js = self._outputs
        g, H = assemble_gauss_newton(atr, btr, ata, atb, btb, js)
        return float(cost[0]), g, H

    def solve(self, u0: np.ndarray, params: np.ndarray) -> SolveResult:
        """Minimise 1/2 ||r(U, P)||^2 over lower <= U <= upper from u0."""
        t_start = time.perf_counter()
        s = self.settings
        self._p[:] = params
        u = np.clip(np.asarray(u0, dtype=float), self.lower, self.upper)
        cost, g, H = self._evaluate(u)
        start_cost = cost
        if not (np.isfinite(cost) and np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            return SolveResult(u, cost, cost, 0, NON_FINITE, float("nan"), time.perf_counter() - t_start)
        mu = s.initial_damping * max(float(np.max(np.diag(H))), 1.0)
        nu = 2.0
        status = MAX_ITERATIONS
        iterations = 0
        pg = projected_gradient(u, g, self.lower, self.upper)
        for iterations in range(1, s.max_iterations + 1):
            if np.max(np.abs(pg)) <= s.gradient_tolerance * (1.0 + cost):
                status = CONVERGED_GRADIENT
                iterations -= 1
                break
            at_lower = (u <= self.lower + BOUND_SLACK) & (g > 0)
            at_upper = (u >= self.upper - BOUND_SLACK) & (g < 0)
            free = ~(at_lower | at_upper)
            accepted = False
            while not accepted:
                step = np.zeros_like(u)
                Hf = H[np.ix_(free, free)]
                Hf[np.diag_indices_from(Hf)] += mu
                try:
                    step[free] = np.linalg.solve(Hf, -g[free])
                except np.linalg.LinAlgError:
                    step[:] = 0.0
                u_new = np.clip(u + step, self.lower, self.upper)
                d = u_new - u
                predicted = -(g @ d + 0.5 * d @ (H @ d))
                cost_new, g_new, H_new = self._evaluate(u_new)
                actual = cost - cost_new
                finite = np.isfinite(cost_new) and np.all(np.isfinite(g_new)) and np.all(np.isfinite(H_new))
                if finite and predicted > 0 and actual > 0:
                    rho = actual / predicted
                    mu *= max(MIN_DAMPING_SHRINK, 1.0 - (2.0 * rho - 1.0) ** 3)
                    nu = 2.0
                    accepted = True
                else:
                    mu *= nu
                    nu *= 2.0
                    if mu > s.max_damping:
                        break
            if not accepted:
                status = NO_DESCENT
                break
            u, cost, g, H = u_new, cost_new, g_new, H_new
            pg = projected_gradient(u, g, self.lower, self.upper)
            if actual <= s.relative_cost_tolerance * max(cost, 1e-300):
                status = CONVERGED_COST
                break
        else:
            if np.max(np.abs(pg)) <= s.gradient_tolerance * (1.0 + cost):
                status = CONVERGED_GRADIENT
        return SolveResult(
            controls=u, cost=cost, start_cost=start_cost, iterations=iterations, status=status,
            projected_gradient=float(np.max(np.abs(pg))), solve_time_s=time.perf_counter() - t_start)


class SqpReference:
    """CasADi's sqpmethod with a Gauss-Newton Hessian (`hess_lag` = J^T J) and qrqp, same problem.

    For the benchmark only: the best stock CasADi solver of notes/planner.md.
    """

    def __init__(self, problem: ProblemFunctions, lower: np.ndarray, upper: np.ndarray,
                 max_iterations: int = 100, tolerance: float = 1e-8) -> None:
        layout = problem.layout
        U = ca.MX.sym("U", layout.num_controls)
        P = ca.MX.sym("P", layout.size)
        cost, _, H = problem.gauss_newton(U, P)
        sigma = ca.MX.sym("sigma")
        lam_g = ca.MX.sym("lam_g", 0)
        hess = ca.Function("hess_lag", [U, P, sigma, lam_g], [ca.triu(sigma * H)],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        nlp = {"x": U, "p": P, "f": problem.cost(U, P)}
        opts = {
            "qpsol": "qrqp",
            "qpsol_options": {"print_iter": False, "print_header": False, "error_on_fail": False},
            "hess_lag": hess,
            "print_time": False, "print_header": False, "print_iteration": False, "print_status": False,
            "max_iter": max_iterations, "tol_du": tolerance, "tol_pr": tolerance,
            "error_on_fail": False,
        }
        self.solver = ca.nlpsol("sqp", "sqpmethod", nlp, opts)
        self.lower = lower
        self.upper = upper

    def solve(self, u0: np.ndarray, params: np.ndarray) -> SolveResult:
        t_start = time.perf_counter()
        out = self.solver(x0=u0, p=params, lbx=self.lower, ubx=self.upper)
        elapsed = time.perf_counter() - t_start
        stats = self.solver.stats()
        u = np.array(out["x"]).ravel()
        return SolveResult(
            controls=u, cost=float(out["f"]), start_cost=float("nan"),
            iterations=int(stats.get("iter_count", -1)),
            status=str(stats.get("return_status", "unknown")),
            projected_gradient=float("nan"), solve_time_s=elapsed)
