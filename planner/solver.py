"""Projected Levenberg-Marquardt on the condensed Gauss-Newton Function, and CasADi's sqpmethod for comparison.

The choice is measured (`pioformer bench planner`, planner/bench.py): one CasADi Function
returning cost, gradient and the condensed Gauss-Newton Hessian, called through a preallocated
buffer, with the box bounds handled by projection (free variables only in the damped Newton
system), beat every stock CasADi solver on this problem. `SqpReference` is the best stock one
(sqpmethod with a Gauss-Newton Hessian and qrqp), kept for the benchmark.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dposv

from .config import SolverSettings
from .dynamics import STATE_DIM
from .residuals import TERMS, ProblemFunctions, assemble_smooth_gauss_newton, hinge_jacobian
from .safety_rows import LastBinding

#: Statuses of `ProjectedLevenbergMarquardt.solve`; CONVERGED_STATUSES count as converged.
CONVERGED_GRADIENT = "converged_gradient"  #: scaled projected gradient below tolerance (`stationarity`)
#: the last accepted steps stopped lowering the cost (SolverSettings.cost_convergence_tolerance)
CONVERGED_COST = "converged_cost"
STALLED = "stalled"  #: accepted steps stopped changing the cost, gradient not below tolerance
MAX_ITERATIONS = "max_iterations"
NO_DESCENT = "no_descent"  #: damping exceeded max_damping without a descent step
NON_FINITE = "non_finite"  #: cost, gradient or Hessian not finite at the start
CONVERGED_STATUSES = (CONVERGED_GRADIENT, CONVERGED_COST)

#: Nielsen's damping update: shrink by at most this factor after a good step.
MIN_DAMPING_SHRINK = 1.0 / 3.0
#: Floor of the Gauss-Newton curvature H_ii in `stationarity` (a control no residual sees).
CURVATURE_FLOOR = 1e-6
#: Largest epsilon of the epsilon-active set, as a fraction of each control's range.
ACTIVE_SET_FRACTION = 0.02
#: A variable within this of a bound counts as on the bound.
BOUND_SLACK = 1e-12
#: Semismooth Newton rounds on the hinge model per step (it settles in 1-3).
MAX_HINGE_ROUNDS = 4
#: Inactive hinge rows farther than this [m] from activation are left out of a step's model
#: (a step that reaches them anyway is rejected by the true cost).
CANDIDATE_REACH = 8.0
#: Times a Newton step may add the free variables it carries past a bound to the fixed ones.
MAX_BOUND_ADDITIONS = 3
#: Backtracking of one round's Newton point on the (convex) model, along the projection arc.
BACKTRACK_FACTORS = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)
#: Backtracking of the projected-gradient (Cauchy) step when no Newton point decreases the model.
CAUCHY_FACTORS = (1.0, 0.3, 0.1, 0.03, 0.01, 3e-3, 1e-3)


@dataclass
class SolveResult:
    controls: np.ndarray  #: [2T] flat (a_0, delta_0, ...)
    cost: float
    start_cost: float
    iterations: int
    status: str
    projected_gradient: float  #: infinity norm of the projected gradient at the returned point
    solve_time_s: float
    stationarity: float = float("nan")  #: `stationarity` at the returned point (converged_gradient: below tolerance)

    @property
    def converged(self) -> bool:
        return self.status in CONVERGED_STATUSES


def _solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A x = b for the damped Gauss-Newton matrix (symmetric, positive definite for mu > 0):
    LAPACK's Cholesky solve (less call overhead than np.linalg.solve), LU if A is not
    numerically positive definite."""
    _, x, info = dposv(A, b, lower=True)
    return x if info == 0 else np.linalg.solve(A, b)


def projected_gradient(u: np.ndarray, g: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """u - clip(u - g): zero exactly at a first-order point of the box-bounded problem."""
    return u - np.clip(u - g, lower, upper)


def stationarity(pg: np.ndarray, H: np.ndarray, cost: float) -> float:
    """max_i pg_i^2 / (2 H_ii (1 + cost)): the largest relative cost decrease one control alone offers.

    The projected gradient scaled by the Gauss-Newton curvature: raw gradients differ by
    five orders of magnitude between early steering (lever arm v t) and late acceleration,
    so a raw threshold either stops early on the ones or never on the others.
    """
    curvature = np.maximum(np.diag(H), CURVATURE_FLOOR)
    return float(np.max(pg * pg / (2.0 * curvature)) / (1.0 + cost))


def convergence_status(pg: np.ndarray, H: np.ndarray, costs: list[float], settings: SolverSettings) -> str | None:
    """CONVERGED_GRADIENT at a stationary point (projected gradient pg, Hessian H), CONVERGED_COST
    where the last cost_convergence_window accepted steps (costs: the start's cost, then the cost
    after each) stopped lowering the cost, None otherwise."""
    s, cost = settings, costs[-1]
    if stationarity(pg, H, cost) <= s.stationarity_tolerance:
        return CONVERGED_GRADIENT
    window = s.cost_convergence_window
    if len(costs) > window and costs[-1 - window] - cost <= s.cost_convergence_tolerance * cost:
        return CONVERGED_COST
    return None


def bounded_newton(Hm: np.ndarray, gm: np.ndarray, mu: float, u: np.ndarray, free: np.ndarray, move: np.ndarray,
                   near_bound: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Newton step of the damped quadratic (Hm + mu I, gm) over the free variables, the
    others moved by `move`; a free variable near a bound (`near_bound`) that the step
    carries past it joins the fixed ones on that bound and the rest are solved again (up
    to MAX_BOUND_ADDITIONS times); lower <= u <= upper are the box bounds.

    Clipping such a step instead bends it off the model's minimiser, often so far that
    only a tiny fraction of it decreases the model, and the solver then crawls along the
    bound (a plan steering at full lock). Variables far from their bounds are left to the
    clipping and backtracking: fixing them on a bound would take a long step on a model
    that is only trusted nearby, into another basin (brake -> accelerate through a car).
    """
    n = len(u)
    for _ in range(MAX_BOUND_ADDITIONS + 1):
        if free.all():
            step = _solve_spd(Hm + mu * np.eye(n), -gm)
        else:
            # the fixed variables' rows and columns become identity rows fixing their move
            Hf = Hm * np.outer(free, free)
            Hf[np.diag_indices(n)] += np.where(free, mu, 1.0)
            step = _solve_spd(Hf, np.where(free, -(gm + Hm @ move), move))
        over = free & near_bound & (u + step > upper)
        under = free & near_bound & (u + step < lower)
        if not (over.any() or under.any()):
            break
        move = np.where(over, upper - u, np.where(under, lower - u, move))
        free = free & ~(over | under)
    return step


class ProjectedLevenbergMarquardt:
    """Box-bounded Levenberg-Marquardt over the flat control vector, with Nielsen's damping.

    The hinge rows (v >= 0, safety) enter the step's model piecewise: each row's argument
    is linearised, z + Jz d, and the model keeps 1/2 max(0, z + Jz d)^2, its active set
    found by re-solving with the rows the last step predicted active. A plain Gauss-Newton
    model sees a hinge only where it is already active, so its steps run into a neighbour
    (or below v = 0) and get rejected, and the damping it then needs slows every later step.

    Holds preallocated input/output buffers of the Gauss-Newton Function: build one per
    planner and call `solve` each step. The problem's numpy safety rows (problem.safety_rows,
    safety_rows.py) are evaluated beside the Function, on the states it returns, and join its
    hinge rows after CasADi's own.
    """

    def __init__(self, problem: ProblemFunctions, lower: np.ndarray, upper: np.ndarray,
                 settings: SolverSettings) -> None:
        self.problem = problem
        self.settings = settings
        self.lower = self.default_lower = np.asarray(lower, dtype=float)
        self.upper = self.default_upper = np.asarray(upper, dtype=float)
        layout = problem.layout
        n, ns = layout.num_controls, STATE_DIM * layout.steps
        self._u = np.zeros(n)
        self._p = np.zeros(layout.size)
        self._buffers = []  # CasADi's buffers, kept alive with the arrays they write
        # Outputs of gauss_newton_pieces, column-major as CasADi writes them.
        nh = len(problem.hinge_steps)
        self._outputs = (np.zeros(1), np.zeros(n), np.zeros((STATE_DIM, ns), order="F"),
                         np.zeros((n, n), order="F"), np.zeros((n, n), order="F"), np.zeros((ns, n), order="F"),
                         np.zeros(nh), np.zeros((STATE_DIM, nh), order="F"), np.zeros(ns))
        self._trigger = self._buffered(problem.gauss_newton_pieces, self._outputs)
        self._cost_out = (np.zeros(1), np.zeros(ns))
        self._cost_trigger = self._buffered(problem.casadi_cost, self._cost_out)
        self._terms_out = (np.zeros(problem.casadi_term_costs.numel_out(0)), np.zeros(ns))
        self._terms_trigger = self._buffered(problem.casadi_term_costs, self._terms_out)
        self._safety_term = TERMS.index("safety")
        #: The numpy safety rows bound to the parameter vector last given (`_bind`; None where
        #: CasADi holds every row), and the hinge rows' steps: the CasADi rows' (hinge_steps),
        #: then the bound numpy rows'.
        self._binding = None if problem.safety_rows is None else LastBinding(problem.safety_rows)
        self._bound = None
        self._steps = problem.hinge_steps
        self.evaluations = 0  #: Gauss-Newton evaluations since construction
        #: [S, m] the controls each block of state steps depends on (a tree's branches), or None
        self._column_blocks = getattr(layout, "branch_control_index", None)

    def _buffered(self, function: ca.Function, outputs: tuple[np.ndarray, ...]):
        """The trigger of `function` called on (self._u, self._p), writing into `outputs`."""
        buffer, trigger = function.buffer()
        buffer.set_arg(0, memoryview(self._u))
        buffer.set_arg(1, memoryview(self._p))
        for i, out in enumerate(outputs):
            buffer.set_res(i, memoryview(out.reshape(-1, order="F")))
        self._buffers.append(buffer)
        return trigger

    def _bind(self, params: np.ndarray) -> None:
        """Take the parameter vector; gather the numpy safety rows for it (once per vector)."""
        self._p[:] = params
        if self._binding is None:
            return
        bound = self._binding(self._p)
        if bound is not self._bound:
            self._bound = bound
            self._steps = np.concatenate([self.problem.hinge_steps, bound.step])

    def evaluate(self, u: np.ndarray, params: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        """(cost, gradient [2T], Gauss-Newton Hessian J^T J [2T, 2T]) at u."""
        self._bind(params)
        point = self._evaluate(u)
        return point.cost, point.g, point.H

    def cost(self, u: np.ndarray, params: np.ndarray) -> float:
        """1/2 ||r(u)||^2: the CasADi rows through preallocated buffers, plus the numpy rows."""
        self._bind(params)
        self._u[:] = u
        self._cost_trigger()
        cost = float(self._cost_out[0][0])
        return cost if self._bound is None else cost + self._bound.cost(self._cost_out[1])

    def term_costs(self, u: np.ndarray, params: np.ndarray) -> np.ndarray:
        """[len(TERMS)] 1/2 ||r_i(u)||^2 per term (a copy), the numpy rows in "safety"."""
        self._bind(params)
        self._u[:] = u
        self._terms_trigger()
        terms = self._terms_out[0].copy()
        if self._bound is not None:
            terms[self._safety_term] += self._bound.cost(self._terms_out[1])
        return terms

    def _evaluate(self, u: np.ndarray) -> "_Point":
        self._u[:] = u
        self._trigger()
        self.evaluations += 1
        cost, g_out, ata, cross, btb, js_out, z, gz, states = self._outputs
        cost, z, gz = float(cost[0]), z.copy(), gz.copy()
        if self._bound is not None:  # the numpy rows after the CasADi ones (self._steps)
            z_safety, gz_safety = self._bound.arguments(states)
            active_safety = np.maximum(z_safety, 0.0)
            cost += 0.5 * float(active_safety @ active_safety)
            z, gz = np.concatenate([z, z_safety]), np.hstack([gz, gz_safety])
        js = js_out.copy()
        g_s = g_out.copy()
        H_s = assemble_smooth_gauss_newton(g_s, ata, cross, btb, js, self._column_blocks)
        active = np.flatnonzero(z > 0)
        jz = hinge_jacobian(gz, js, self._steps, active)
        g = g_s + jz.T @ z[active]
        H = H_s + jz.T @ jz
        return _Point(cost=cost, g=g, H=H, g_smooth=g_s, H_smooth=H_s, z=z, gz=gz,
                      js=js, active=active, jz_active=jz)

    def solve(self, u0: np.ndarray, params: np.ndarray, lower: np.ndarray | None = None,
              upper: np.ndarray | None = None) -> SolveResult:
        """Minimise 1/2 ||r(U, P)||^2 over lower <= U <= upper from u0 (bounds [n]; None: the
        solver's own, given at construction)."""
        t_start = time.perf_counter()
        s = self.settings
        self.lower = self.default_lower if lower is None else np.asarray(lower, dtype=float)
        self.upper = self.default_upper if upper is None else np.asarray(upper, dtype=float)
        self._bind(params)
        u = np.clip(np.asarray(u0, dtype=float), self.lower, self.upper)
        point = self._evaluate(u)
        cost = start_cost = point.cost
        if not point.finite:
            return SolveResult(u, cost, cost, 0, NON_FINITE, float("nan"), time.perf_counter() - t_start)
        mu = s.initial_damping * max(float(np.max(np.diag(point.H))), 1.0)
        nu = 2.0
        status = MAX_ITERATIONS
        iterations = 0
        pg = projected_gradient(u, point.g, self.lower, self.upper)
        costs = [cost]  # after each accepted step, for the cost convergence test
        for iterations in range(1, s.max_iterations + 1):
            converged = convergence_status(pg, point.H, costs, s)
            if converged is not None:
                status = converged
                iterations -= 1
                break
            g = point.g
            # epsilon-active set (Bertsekas' projected Newton): near a bound and pushed onto it.
            eps = np.minimum(ACTIVE_SET_FRACTION * (self.upper - self.lower), np.max(np.abs(pg))) + BOUND_SLACK
            at_lower = (u <= self.lower + eps) & (g > 0)
            at_upper = (u >= self.upper - eps) & (g < 0)
            free = ~(at_lower | at_upper)
            # The epsilon-active variables move onto their bound; the rest take the Newton step.
            bound_step = np.where(at_lower, self.lower - u, np.where(at_upper, self.upper - u, 0.0))
            # Variables this close to a bound may be fixed on it when a Newton step pushes them past it.
            near_bound = (u <= self.lower + eps) | (u >= self.upper - eps)
            accepted = False
            while not accepted:
                d, predicted = self._step(u, free, bound_step, near_bound, point, mu)
                if predicted > 0:
                    u_new = u + d
                    new = self._evaluate(u_new)
                    actual = cost - new.cost
                if predicted > 0 and new.finite and actual > 0:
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
            u, point, cost = u_new, new, new.cost
            pg = projected_gradient(u, point.g, self.lower, self.upper)
            if actual <= s.relative_cost_tolerance * max(cost, 1e-300):
                status = STALLED
                break
            costs.append(cost)
        else:
            status = convergence_status(pg, point.H, costs, s) or MAX_ITERATIONS
        return SolveResult(
            controls=u, cost=cost, start_cost=start_cost, iterations=iterations, status=status,
            projected_gradient=float(np.max(np.abs(pg))), solve_time_s=time.perf_counter() - t_start,
            stationarity=stationarity(pg, point.H, cost))

    def _step(self, u: np.ndarray, free: np.ndarray, bound_step: np.ndarray, near_bound: np.ndarray,
              point: "_Point", mu: float) -> tuple[np.ndarray, float]:
        """Damped Gauss-Newton step d (projected on the box) and the model's predicted decrease.

        Model (convex, piecewise quadratic):
            m(d) = g_s d + 1/2 d^T (H_s + mu I) d + 1/2 sum_i (max(0, z_i + Jz_i d)^2 - max(0, z_i)^2),
        smooth rows Gauss-Newton, hinge rows linearised. Minimised by a semismooth Newton
        iteration: solve with the rows active at the current d (`bounded_newton`), keep the
        first point of the projection arc clip(u + d + alpha (step - d)) that lowers the
        model, stop when the active set repeats.
        """
        n = len(u)
        # Rows that a step can plausibly activate: active, or within CANDIDATE_REACH metres
        # (z / |dz/dS| is the distance to activation for a distance-like hinge argument).
        reach = np.sqrt(np.einsum("ir,ir->r", point.gz, point.gz)) * CANDIDATE_REACH
        rows = np.flatnonzero(point.z > -reach)
        z, gz, steps = point.z[rows], point.gz[:, rows], self._steps[rows]
        before = np.maximum(0.0, z)
        base = 0.5 * before @ before
        g_s, H_s, js = point.g_smooth, point.H_smooth, point.js

        def model(d: np.ndarray) -> tuple[float, np.ndarray]:
            ds = (js @ d).reshape(-1, STATE_DIM)  # [T, 4] state change of the linearised rollout
            zd = z + np.einsum("ir,ri->r", gz, ds[steps])
            after = np.maximum(0.0, zd)
            value = g_s @ d + 0.5 * d @ (H_s @ d) + 0.5 * mu * (d @ d) + 0.5 * (after @ after) - base
            return value, zd

        def newton(bound: np.ndarray) -> tuple[float, np.ndarray, float | None]:
            """(model value, step, plain-GN predicted decrease or None) from d = 0 with the
            fixed variables moved by `bound`: semismooth Newton rounds on the hinge rows."""
            d = np.zeros(n)
            best = 0.0  # m(0)
            active = np.flatnonzero(z > 0)  # indices into rows: the same rows as point.active
            jz = point.jz_active
            rounds = MAX_HINGE_ROUNDS if self.settings.hinge_model else 1
            for round_ in range(rounds):
                Hm = H_s + jz.T @ jz
                gm = g_s + jz.T @ z[active]  # the piece of the active rows, linearised at d = 0
                try:
                    step = bounded_newton(Hm, gm, mu, u, free, bound, near_bound, self.lower, self.upper)
                except np.linalg.LinAlgError:
                    break
                if not self.settings.hinge_model:  # plain Gauss-Newton model: rows active at u only
                    candidate = np.clip(u + step, self.lower, self.upper) - u
                    return 0.0, candidate, -(gm @ candidate + 0.5 * candidate @ (Hm @ candidate))
                improved = False
                for alpha in BACKTRACK_FACTORS:
                    # the projection arc (Bertsekas): scale the step from d, then project
                    trial = np.clip(u + d + alpha * (step - d), self.lower, self.upper) - u
                    value, zd = model(trial)
                    if value < best:
                        best, d, improved = value, trial, True
                        break
                if not improved:
                    break
                new_active = np.flatnonzero(zd > 0)
                if np.array_equal(new_active, active):
                    break
                active = new_active
                jz = hinge_jacobian(gz, js, steps, active)
            return best, d, None

        best, d, plain_decrease = newton(bound_step)
        if plain_decrease is not None:
            return d, plain_decrease
        if best >= 0.0 and np.any(bound_step):
            # Moving the epsilon-active variables onto their bounds can raise the model more
            # than the rest gains (a large curvature along them): keep them where they are.
            best, d, _ = newton(np.zeros(n))
        if best >= 0.0:
            # No Newton point decreased the model (a long step into inactive rows, or one bent
            # by the box): fall back to the projected-gradient (Cauchy) direction.
            best, d = self._cauchy_step(u, point, mu, model, best, d)
        predicted = -(best - 0.5 * mu * d @ d)  # decrease of the undamped model
        return d, predicted

    def _cauchy_step(self, u: np.ndarray, point: "_Point", mu: float, model, best: float, d: np.ndarray
                     ) -> tuple[float, np.ndarray]:
        """(model value, step): the first of CAUCHY_FACTORS along the projected-gradient direction
        (a descent direction of the model whenever the point is not stationary) that lowers
        `model` below `best`, else (best, d) unchanged."""
        pg = projected_gradient(u, point.g, self.lower, self.upper)
        curvature = pg @ (point.H @ pg) + mu * pg @ pg
        t = (pg @ point.g) / curvature if curvature > 0 else 0.0
        if t > 0:
            for alpha in CAUCHY_FACTORS:
                trial = np.clip(u - alpha * t * point.g, self.lower, self.upper) - u
                value, _ = model(trial)
                if value < best:
                    return value, trial
        return best, d


@dataclass
class _Point:
    """Everything the solver keeps about one evaluated control vector."""

    cost: float
    g: np.ndarray  #: full gradient [2T]
    H: np.ndarray  #: full Gauss-Newton Hessian at the current hinge active set
    g_smooth: np.ndarray
    H_smooth: np.ndarray
    z: np.ndarray  #: hinge arguments [Nh]
    gz: np.ndarray  #: dz/dS_t [4, Nh]
    js: np.ndarray  #: dS/dU [4T, 2T]
    active: np.ndarray  #: indices with z > 0
    jz_active: np.ndarray  #: dz/dU of the active rows

    @property
    def finite(self) -> bool:
        return bool(np.isfinite(self.cost) and np.all(np.isfinite(self.g)) and np.all(np.isfinite(self.H)))


class SqpReference:
    """CasADi's sqpmethod with a Gauss-Newton Hessian (`hess_lag` = J^T J) and qrqp, same problem.

    For the benchmark only: the fastest stock CasADi solver on this problem. Needs the
    symbolic (interpreted) Functions: compiled ones have no derivatives.
    """

    def __init__(self, problem: ProblemFunctions, lower: np.ndarray, upper: np.ndarray,
                 max_iterations: int = 100, tolerance: float = 1e-8) -> None:
        layout = problem.layout
        U = ca.MX.sym("U", layout.num_controls)
        P = ca.MX.sym("P", layout.size)
        cost, _, H = problem.gauss_newton(U, P)
        sigma = ca.MX.sym("sigma")
        lam_g = ca.MX.sym("lam_g", 0)
        hess = ca.Function("hess_lag", [U, P, sigma, lam_g], [sigma * H],
                           ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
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

    def solve(self, u0: np.ndarray, params: np.ndarray, lower: np.ndarray | None = None,
              upper: np.ndarray | None = None) -> SolveResult:
        t_start = time.perf_counter()
        out = self.solver(x0=u0, p=params, lbx=self.lower if lower is None else lower,
                          ubx=self.upper if upper is None else upper)
        elapsed = time.perf_counter() - t_start
        stats = self.solver.stats()
        u = np.array(out["x"]).ravel()
        return SolveResult(
            controls=u, cost=float(out["f"]), start_cost=float("nan"),
            iterations=int(stats.get("iter_count", -1)),
            status=str(stats.get("return_status", "unknown")),
            projected_gradient=float("nan"), solve_time_s=elapsed)
