"""The residuals xi_i C_i of paper eq. 34 as one CasADi graph, and the Functions built from it.

Decision variables U: [2T] = (a_0, delta_0, a_1, delta_1, ...). Everything that varies
from call to call is in one parameter vector P (layout: `ProblemLayout`), so the graph
is built once per planner; the cost weights are parameters too (block "weights", TERMS
order), so one graph, and one compiled library (compiled.py), serves every weighting.
Residual blocks, in order (TERMS):
    acceleration          w_a a_t                                   [T]
    jerk                  w_j (a_t - a_{t-1}) / dt                 [T] (t = 0 against the applied control)
    jerk_limit            w_jl softplus(|j_t| - j_max)             [T] (nuPlan's jerk bound, smooth)
    steering              w_d delta_t                               [T]
    steering_rate         w_dr (delta_t - delta_{t-1}) / dt        [T]
    lateral_acceleration  w_lat v_{t-1}^2 sin(beta_t) / (L/2)      [T] (v times yaw rate)
    yaw_acceleration_limit w_ya softplus(|v_{t-1} (sin beta_t - sin beta_{t-1})| / (L/2) / dt - r'_max) [T]
                          (nuPlan's yaw-acceleration bound, smooth; t = 0 against the applied control)
    lane_lateral          w_l (2 l - k (s^2 + l^2)) / (1 + sqrt(q)) [T] distance to the osculating circle
    lane_heading          w_h sin(psi - psi_r - atan2(k s, 1 - k l)) [T]
    speed                 w_v (v_t - v_ref,t)                       [T]
    nonnegative_speed     w_0 min(0, v_t)                           [T] (stiff: v >= 0)
    safety                w_s sqrt(p_jk) max(0, c* - c_jkti)        [M K T D] footprint clearance
    yield_gap             w_y max(0, s_t + g0 + tau v_t - lim_t)    [T] route arc length (conflicts.py)
with (s, l) the step's position in the reference point's frame,
q = 1 - 2 k l + k^2 (s^2 + l^2) (lane_lateral is the distance to the reference point's
osculating circle). Safety (config.SafetyMargins): ego
disc i (of D, at offset o_i along the planned heading psi_t) against neighbour j's mode k
at step t as a capsule (segment of half length h_j along its predicted direction, radius
r_j): c_jkti = |disc centre - nearest segment point| (smooth) and the parameter
c*_j = r_disc + r_j + buffer. Yield: s_t = s_ref,t + (the step's along-track offset from
its reference point), the ego centre's arc length, monotone in progress; lim_t the
arc length the ego's centre must stay behind (conflicts.py; +inf-like where no yield).

The condensed Gauss-Newton Function: with r(S, U), A = dr/dS,
B = dr/dU, Js = dS/dU through the rollout,
    g = Js^T A^T r + B^T r,   H = Js^T (A^T A) Js + Js^T A^T B + B^T A Js + B^T B,
where A^T A is block-diagonal (every residual touches one step's state), so H costs
far fewer operations than forming J = A Js + B and J^T J. The hinge rows (v >= 0 and
safety: sign * max(0, z)) are kept out of these pieces: the Function returns their
arguments z and dz/dS_t, and the solver models them piecewise (solver.py). By default
(PlannerConfig.safety_rows) the safety rows are not CasADi expressions at all: numpy
evaluates them on the states the Function returns (safety_rows.py), and only the reference
Functions of every row build their expressions, on first use.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property, partial
from types import SimpleNamespace
from typing import Callable

import casadi as ca
import numpy as np

from motion.bicycle import slip_angle

from .config import SAFETY_ROWS_NUMPY, PlannerConfig
from .dynamics import CONTROL_DIM, STATE_DIM, rollout_symbolic
from .safety_rows import SafetyBlock, SafetyRows

TERMS = (
    "acceleration", "jerk", "jerk_limit", "steering", "steering_rate", "lateral_acceleration",
    "yaw_acceleration_limit", "lane_lateral", "lane_heading", "speed", "nonnegative_speed", "safety", "yield_gap",
)
#: Softplus temperature [m/s^3] of the jerk_limit residual, and of |jerk| (its smooth absolute value).
JERK_LIMIT_SOFTNESS = 0.2
#: Softplus temperature [rad/s^2] of the yaw_acceleration_limit residual, and of |yaw acceleration|.
YAW_ACCELERATION_LIMIT_SOFTNESS = 0.1
#: yield_limit value meaning "no yield at this step" (far beyond any horizon) [m].
NO_YIELD_LIMIT = 1.0e4


@dataclass(frozen=True)
class ProblemLayout:
    """Sizes and the packing of the parameter vector P."""

    steps: int  #: T
    neighbours: int  #: M slots
    modes: int  #: K
    discs: int = 3  #: D ego discs

    @property
    def blocks(self) -> tuple[tuple[str, tuple[int, ...]], ...]:
        t, m, k = self.steps, self.neighbours, self.modes
        return (
            ("state0", (STATE_DIM,)),  # x, y, psi, v now
            ("previous_control", (CONTROL_DIM,)),  # the control applied last step
            ("previous_valid", (1,)),  # 1 if previous_control is known (jerk/rate at t = 0)
            ("ref_xy", (t, 2)),  # lane reference points
            ("ref_heading", (t,)),
            ("ref_curvature", (t,)),
            ("ref_speed", (t,)),  # min(speed limit, sqrt(a_lat_max / |k|))
            ("ref_arclength", (t,)),  # route arc length of each reference point
            ("ego_disc_offset", (self.discs,)),  # ego disc centres along its axis [m]
            ("nbr_pos", (m, k, t, 2)),  # predicted neighbour centres
            ("nbr_dir", (m, k, t, 2)),  # unit direction of motion (cos, sin)
            ("nbr_sqrt_weight", (m, k)),  # sqrt(probability * valid)
            ("nbr_margin", (m, 2)),  # capsule half segment h_j [m], clearance target c*_j [m]
            ("yield_limit", (t,)),  # arc length the ego centre (plus its gap) stays behind; NO_YIELD_LIMIT: none
            ("weights", (len(TERMS),)),  # xi_i of CostWeights in TERMS order
        )

    @property
    def num_controls(self) -> int:
        return CONTROL_DIM * self.steps

    @cached_property
    def slices(self) -> dict[str, tuple[slice, tuple[int, ...]]]:
        out, at = {}, 0
        for name, shape in self.blocks:
            size = int(np.prod(shape))
            out[name] = (slice(at, at + size), shape)
            at += size
        return out

    @cached_property
    def size(self) -> int:
        return sum(int(np.prod(shape)) for _, shape in self.blocks)

    @property
    def term_sizes(self) -> dict[str, int]:
        sizes = {name: self.steps for name in TERMS}
        sizes["safety"] = self.neighbours * self.modes * self.steps * self.discs
        return sizes

    @property
    def num_residuals(self) -> int:
        return sum(self.term_sizes.values())

    def pack(self, **arrays: np.ndarray) -> np.ndarray:
        """One float64 parameter vector from every block (C order within a block)."""
        missing = set(self.slices) - set(arrays)
        if missing:
            raise ValueError(f"ProblemLayout.pack is missing blocks {sorted(missing)}")
        return self.replace(np.zeros(self.size), **arrays)

    def block(self, params: np.ndarray, name: str) -> np.ndarray:
        """The named block of the parameter vector `params`, in its shape (a copy)."""
        sl, shape = self.slices[name]
        return np.array(params[sl], dtype=float).reshape(shape)

    def replace(self, params: np.ndarray, **arrays: np.ndarray) -> np.ndarray:
        """A copy of the parameter vector `params` with the named blocks replaced."""
        out = np.array(params, dtype=float)
        slices = self.slices
        unknown = set(arrays) - set(slices)
        if unknown:
            raise ValueError(f"ProblemLayout has no blocks {sorted(unknown)}")
        for name, value in arrays.items():
            sl, shape = slices[name]
            value = np.asarray(value, dtype=float)
            if value.shape != shape:
                raise ValueError(f"parameter block {name!r} has shape {value.shape}, expected {shape}")
            out[sl] = value.reshape(-1)
        return out


def _block(p: ca.SX, layout: ProblemLayout, name: str) -> ca.SX:
    sl, _ = layout.slices[name]
    return p[sl]


#: The hinge terms: residual = sign * max(0, z) with z a smooth function of one step's state.
HINGE_TERMS = {"nonnegative_speed": -1.0, "safety": 1.0, "yield_gap": 1.0}


def weight_vector(config: PlannerConfig) -> np.ndarray:
    """[len(TERMS)] the "weights" parameter block of config.weights."""
    return np.array([getattr(config.weights, name) for name in TERMS], dtype=float)


def residual_column(smooth: dict[str, ca.SX], hinge_args: dict[str, ca.SX]) -> ca.SX:
    """Residual column (TERMS order) of the smooth blocks and the hinge arguments of
    build_residual_blocks; a hinge term missing from hinge_args (numpy safety rows) is left out."""
    blocks = dict(smooth)
    for name, sign in HINGE_TERMS.items():
        if name in hinge_args:
            blocks[name] = sign * ca.fmax(0, hinge_args[name])
    return ca.vertcat(*(blocks[name] for name in TERMS if name in blocks))


def column_term_rows(layout: ProblemLayout, terms: tuple[str, ...] = TERMS, at: int = 0) -> list[np.ndarray]:
    """Per term of TERMS, its rows in a residual column of `layout` holding `terms` (TERMS order)
    from row `at` on; a term left out of the column has none."""
    rows, end = [], at
    for name in TERMS:
        size = layout.term_sizes[name] if name in terms else 0
        rows.append(np.arange(end, end + size))
        end += size
    return rows


def build_residual_blocks(config: PlannerConfig, layout: ProblemLayout, states: ca.SX, controls_flat: ca.SX,
                          params: ca.SX, with_safety: bool = True) -> tuple[dict[str, ca.SX], dict[str, ca.SX]]:
    """The smooth residual blocks, and the hinge arguments z of HINGE_TERMS (residual sign * max(0, z));
    without the safety rows' (most of a build) where not `with_safety`.

    Every hinge argument depends on one step's state only: z_nonneg,t = -w_0 v_t,
    z_safety,jkti = w_s sqrt(p_jk) (c*_j - c_jkti), z_yield,t = w_y (s_t + g0 + tau v_t - lim_t).
    """
    T = layout.steps
    weights = _block(params, layout, "weights")
    w = SimpleNamespace(**{name: weights[i] for i, name in enumerate(TERMS)})  # xi_i by term name
    dt, half_l = config.step_s, 0.5 * config.wheelbase
    S = ca.reshape(states, STATE_DIM, T)  # column t = state after step t
    U = ca.reshape(controls_flat, CONTROL_DIM, T)  # column t = (a_t, delta_t)
    state0 = _block(params, layout, "state0")
    prev_u = _block(params, layout, "previous_control")
    prev_ok = _block(params, layout, "previous_valid")[0]
    ref_xy = ca.reshape(_block(params, layout, "ref_xy"), 2, T)
    ref_psi = _block(params, layout, "ref_heading")
    ref_k = _block(params, layout, "ref_curvature")
    ref_v = _block(params, layout, "ref_speed")
    ref_s = _block(params, layout, "ref_arclength")
    yield_limit = _block(params, layout, "yield_limit")

    a, delta = U[0, :].T, U[1, :].T  # [T]
    x, y, psi, v = S[0, :].T, S[1, :].T, S[2, :].T, S[3, :].T
    a_prev = ca.vertcat(prev_u[0], a[:-1])
    d_prev = ca.vertcat(prev_u[1], delta[:-1])
    first_mask = ca.vertcat(prev_ok, ca.DM.ones(T - 1))
    v_start = ca.vertcat(state0[3], v[:-1])  # speed at the start of each step
    beta = slip_angle(delta, ca.atan, ca.tan)
    # Yaw acceleration [T] of the steering: v_{t-1} (sin beta_t - sin beta_{t-1}) / (L/2) / dt, at one
    # step's speed so that the row touches one state (A^T A block-diagonal); the speed change's own
    # part, sin(beta) a / (L/2), is below 0.2 rad/s^2 within the normal bounds.
    sin_beta_prev = ca.vertcat(ca.sin(slip_angle(prev_u[1], ca.atan, ca.tan)), ca.sin(beta[:-1]))
    yaw_acceleration = v_start * (ca.sin(beta) - sin_beta_prev) / half_l / dt

    blocks = {
        "acceleration": w.acceleration * a,
        "jerk": w.jerk * first_mask * (a - a_prev) / dt,
        "jerk_limit": w.jerk_limit * first_mask * _softplus(
            ca.sqrt(((a - a_prev) / dt) ** 2 + JERK_LIMIT_SOFTNESS ** 2) - config.max_jerk, JERK_LIMIT_SOFTNESS),
        "steering": w.steering * delta,
        "steering_rate": w.steering_rate * first_mask * (delta - d_prev) / dt,
        "lateral_acceleration": w.lateral_acceleration * v_start ** 2 * ca.sin(beta) / half_l,
        "yaw_acceleration_limit": w.yaw_acceleration_limit * first_mask * _softplus(
            ca.sqrt(yaw_acceleration ** 2 + YAW_ACCELERATION_LIMIT_SOFTNESS ** 2) - config.max_yaw_acceleration,
            YAW_ACCELERATION_LIMIT_SOFTNESS),
    }
    s_loc = _lane_blocks(blocks, w, ref_xy, ref_psi, ref_k, x, y, psi)
    blocks["speed"] = w.speed * (v - ref_v)
    hinge_args = {"nonnegative_speed": -w.nonnegative_speed * v}

    # Yield: the centre's arc length along the route, exact to first order off the reference point.
    gaps = config.conflicts
    hinge_args["yield_gap"] = w.yield_gap * (ref_s + s_loc + gaps.standstill_gap + gaps.time_gap * v - yield_limit)

    if with_safety:
        hinge_args["safety"] = _safety_clearances(config, layout, w.safety, params, x, y, psi)
    return blocks, hinge_args


def _lane_blocks(blocks: dict, w: SimpleNamespace, ref_xy: ca.SX, ref_psi: ca.SX, ref_k: ca.SX, x: ca.SX,
                 y: ca.SX, psi: ca.SX) -> ca.SX:
    """Add the lane adherence blocks, exact on the osculating circle of each reference point, to
    `blocks`; returns s_loc [T], each step's along-track offset from its reference point."""
    c_r, s_r = ca.cos(ref_psi), ca.sin(ref_psi)
    dx, dy = x - ref_xy[0, :].T, y - ref_xy[1, :].T
    s_loc = c_r * dx + s_r * dy
    l_loc = -s_r * dx + c_r * dy
    rho2 = s_loc ** 2 + l_loc ** 2
    q = 1 - 2 * ref_k * l_loc + ref_k ** 2 * rho2
    blocks["lane_lateral"] = w.lane_lateral * (2 * l_loc - ref_k * rho2) / (1 + ca.sqrt(q))
    blocks["lane_heading"] = w.lane_heading * ca.sin(psi - ref_psi - ca.atan2(ref_k * s_loc, 1 - ref_k * l_loc))
    return s_loc


def _safety_clearances(config: PlannerConfig, layout: ProblemLayout, w_safety: ca.SX, params: ca.SX, x: ca.SX,
                       y: ca.SX, psi: ca.SX) -> ca.SX:
    """The safety hinge arguments [M K T D] (neighbour, mode, step, disc order): footprint
    clearance of the ego discs against each neighbour mode's capsule (config.SafetyMargins)."""
    T, M, K, D = layout.steps, layout.neighbours, layout.modes, layout.discs
    nbr_pos = _block(params, layout, "nbr_pos")  # C order [M, K, T, 2]
    nbr_dir = _block(params, layout, "nbr_dir")
    nbr_w = _block(params, layout, "nbr_sqrt_weight")  # [M, K]
    nbr_margin = _block(params, layout, "nbr_margin")  # [M, 2]
    disc_offset = _block(params, layout, "ego_disc_offset")
    eps2 = config.margins.smoothing ** 2
    safety = []
    cos_psi, sin_psi = ca.cos(psi), ca.sin(psi)
    for j in range(M):
        half_seg, target = nbr_margin[2 * j], nbr_margin[2 * j + 1]
        for k in range(K):
            weight = w_safety * nbr_w[j * K + k]
            base = (j * K + k) * T * 2
            for t in range(T):
                i = base + 2 * t
                px, py, c, s = nbr_pos[i], nbr_pos[i + 1], nbr_dir[i], nbr_dir[i + 1]
                for d in range(D):
                    ddx = x[t] + disc_offset[d] * cos_psi[t] - px
                    ddy = y[t] + disc_offset[d] * sin_psi[t] - py
                    along = ca.fmin(ca.fmax(c * ddx + s * ddy, -half_seg), half_seg)
                    ex, ey = ddx - along * c, ddy - along * s
                    safety.append(weight * (target - ca.sqrt(ex ** 2 + ey ** 2 + eps2)))
    return ca.vertcat(*safety) if safety else ca.SX(0, 1)


def _softplus(x, softness: float):
    """softness * log(1 + exp(x / softness)), overflow-free: a smooth max(0, x)."""
    return ca.fmax(x, 0) + softness * ca.log1p(ca.exp(-ca.fabs(x) / softness))


def hinge_steps(layout: ProblemLayout, terms: tuple[str, ...] = tuple(HINGE_TERMS)) -> np.ndarray:
    """[Nh] the step whose state each hinge row of `terms` (in HINGE_TERMS order) depends on."""
    T = layout.steps
    steps = {"nonnegative_speed": np.arange(T), "yield_gap": np.arange(T),
             # (j, k, t, disc) order
             "safety": np.tile(np.repeat(np.arange(T), layout.discs), layout.neighbours * layout.modes)}
    return np.concatenate([steps[name] for name in HINGE_TERMS if name in terms])


def casadi_hinge_terms(config: PlannerConfig) -> tuple[str, ...]:
    """The hinge terms (HINGE_TERMS order) whose rows the CasADi Functions evaluate; the safety
    rows go to numpy (safety_rows.py) unless PlannerConfig.safety_rows says "casadi"."""
    return tuple(name for name in HINGE_TERMS if not (name == "safety" and config.safety_rows == SAFETY_ROWS_NUMPY))


@dataclass
class ProblemFunctions:
    """CasADi Functions of (U [2T], P) built once per planner: those the solver calls, and the
    reference Functions of every row (`residual`, `cost`, `term_costs`, `jacobian`,
    `gauss_newton`), built on first use."""

    layout: ProblemLayout
    #: (U, P) -> cost [1] of the CasADi rows (every row but `safety_rows`), then the condensed
    #: Gauss-Newton pieces of the smooth rows: g [2T], A^T A blocks [4, 4T], Js^T A^T B [2T, 2T],
    #: B^T B [2T, 2T], Js [4T, 2T]; then the CasADi hinge rows: z [Nh] and dz/dS_t [4, Nh] (each
    #: row's own step t = hinge_steps); then the states S [4T]
    gauss_newton_pieces: ca.Function
    hinge_steps: np.ndarray  #: [Nh]
    hinge_signs: np.ndarray  #: [Nh] residual = sign * max(0, z)
    states: ca.Function  #: (U, P) -> S [4T]
    casadi_cost: ca.Function  #: (U, P) -> cost [1] of the CasADi rows, S [4T]
    #: (U, P) -> [len(TERMS)] 1/2 ||r_i||^2 per term of the CasADi rows, S [4T]
    casadi_term_costs: ca.Function
    #: the rows evaluated in numpy (PlannerConfig.safety_rows), None where CasADi holds every row
    safety_rows: SafetyRows | None = None
    #: the rows of the every-row residual column r that make each term (TERMS order)
    term_rows: tuple = ()
    #: () -> (U, P, r(U), S, r(S, U), S(U)) of every row; where the safety rows are numpy ones,
    #: their expressions are most of a build, so they are built only when a reference needs them
    build_symbols: Callable[[], tuple] | None = field(default=None, repr=False, compare=False)
    _symbols: tuple = ()  #: what build_symbols built
    _built: dict = field(default_factory=dict, repr=False, compare=False)  #: the reference Functions built

    @property
    def symbols(self) -> tuple:
        """(U, P, r(U), S, r(S, U), S(U)) of every row, built on first use."""
        if not self._symbols:
            self._symbols = self.build_symbols()
        return self._symbols

    def reference_function(self, name: str, build: Callable[[], ca.Function]) -> ca.Function:
        """The reference Function `name`, made by `build` on first use and kept."""
        if name not in self._built:
            self._built[name] = build()
        return self._built[name]

    @property
    def residual(self) -> ca.Function:
        """(U, P) -> r [R], every row."""
        return self.reference_function("residual", lambda: ca.Function(
            "residual", self.symbols[:2], [self.symbols[2]]))

    @property
    def cost(self) -> ca.Function:
        """(U, P) -> 1/2 ||r||^2 [1], every row (the solver's is `casadi_cost` plus `safety_rows`)."""
        return self.reference_function("cost", lambda: ca.Function(
            "cost", self.symbols[:2], [0.5 * ca.sumsqr(self.symbols[2])]))

    @property
    def term_costs(self) -> ca.Function:
        """(U, P) -> [len(TERMS)] 1/2 ||r_i||^2 per term, every row."""
        return self.reference_function("term_costs", lambda: ca.Function(
            "term_costs", self.symbols[:2], [term_cost_column(self.symbols[2], self.term_rows)]))

    @property
    def jacobian(self) -> ca.Function:
        """(U, P) -> J [R, 2T] dense, for the scipy reference; built on first use (seconds)."""
        def build():
            U, P, r = self.symbols[:3]
            return ca.Function("jacobian", [U, P], [ca.densify(ca.jacobian(r, U))])
        return self.reference_function("jacobian", build)

    @property
    def gauss_newton(self) -> ca.Function:
        """(U, P) -> cost, g [2T], H = J^T J [2T, 2T] all symbolic (for sqpmethod's hess_lag).

        The planner's own solver assembles H in numpy from `gauss_newton_pieces` instead
        (solver.py), which costs a third of the CasADi instructions.
        """
        def build():
            U, P, r_u, S, r_of_s, S_of_u = self.symbols
            # Condensed through the rollout: sqpmethod's fastest Hessian on this problem.
            A, B = ca.jacobian(r_of_s, S), ca.jacobian(r_of_s, U)
            pieces = ca.Function("pieces", [S, U, P], [ca.mtimes(A.T, A), ca.mtimes(A.T, B), ca.mtimes(B.T, B),
                                                       ca.mtimes(A.T, r_of_s), ca.mtimes(B.T, r_of_s)])
            AtA, AtB, BtB, Atr, Btr = pieces(S_of_u, U, P)
            Js = ca.jacobian(S_of_u, U)
            cross = ca.mtimes(Js.T, AtB)
            H = ca.mtimes(ca.mtimes(Js.T, AtA), Js) + cross + cross.T + BtB
            g = ca.mtimes(Js.T, Atr) + Btr
            return ca.Function("gauss_newton", [U, P], [0.5 * ca.sumsqr(r_u), g, ca.densify(H)], {"cse": True})
        return self.reference_function("gauss_newton", build)


def term_cost_column(r: ca.SX, term_rows) -> ca.SX:
    """[len(term_rows)] 1/2 ||r[rows]||^2 of each term's rows of the residual column r."""
    return ca.vertcat(*(0.5 * ca.sumsqr(r[rows.tolist()]) if len(rows) else ca.SX(0) for rows in term_rows))


def assemble_smooth_gauss_newton(g_smooth: np.ndarray, ata_blocks: np.ndarray, cross: np.ndarray,
                                 btb: np.ndarray, js: np.ndarray, column_blocks: np.ndarray | None = None
                                 ) -> np.ndarray:
    """H [n, n] of the smooth rows: Js^T (A^T A) Js + Js^T A^T B + B^T A Js + B^T B (module docstring).

    ata_blocks [4, 4N] holds the N diagonal 4x4 blocks of A^T A side by side, cross is
    Js^T A^T B [n, n] and js is Js [4N, n]; the products run in numpy (BLAS). column_blocks
    [S, m] (a tree's branch_control_index): the N steps are S blocks of N / S steps side by side,
    block b's states depending only on controls column_blocks[b], so Js^T (A^T A) Js is the sum
    of S products of [4N / S, m] blocks (S^2 times fewer operations than the dense product);
    None: one block of every control.
    """
    N = ata_blocks.shape[1] // STATE_DIM
    blocks = ata_blocks.reshape(STATE_DIM, N, STATE_DIM).transpose(1, 0, 2)  # [N, 4, 4]
    H = cross + cross.T + btb
    if column_blocks is None:
        ata_js = np.matmul(blocks, js.reshape(N, STATE_DIM, -1)).reshape(N * STATE_DIM, -1)  # [4N, n]
        return H + js.T @ ata_js
    S = len(column_blocks)
    steps = N // S
    for b, columns in enumerate(column_blocks):
        j_b = js[b * steps * STATE_DIM:(b + 1) * steps * STATE_DIM][:, columns]  # [4N / S, m]
        ata_j = np.matmul(blocks[b * steps:(b + 1) * steps], j_b.reshape(steps, STATE_DIM, -1))
        H[np.ix_(columns, columns)] += j_b.T @ ata_j.reshape(steps * STATE_DIM, -1)
    return H


def hinge_jacobian(gz: np.ndarray, js: np.ndarray, steps: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """dz/dU [len(rows), 2T] of the chosen hinge rows: dz/dS_t (gz [4, Nh]) times dS_t/dU (js [4T, 2T])."""
    T = js.shape[0] // STATE_DIM
    js_t = js.reshape(T, STATE_DIM, -1)
    return np.matmul(gz[:, rows].T[:, None, :], js_t[steps[rows]])[:, 0, :]


def build_problem(config: PlannerConfig, neighbours: int | None = None, modes: int | None = None) -> ProblemFunctions:
    """Build the symbolic problem and its Functions (about a second for 10 neighbours x 6 modes
    with numpy safety rows); modes=1 builds a pair layout (neighbour_pairs.py)."""
    layout = ProblemLayout(steps=config.horizon_steps,
                           neighbours=config.max_neighbours if neighbours is None else neighbours,
                           modes=config.num_modes if modes is None else modes, discs=config.margins.ego_discs)
    hinges = casadi_hinge_terms(config)
    numpy_safety = "safety" not in hinges
    U, P, S, smooth, hinge_args, S_of_u = _robust_rows(config, layout, with_safety=not numpy_safety)
    r_smooth = ca.vertcat(*(smooth[name] for name in TERMS if name not in HINGE_TERMS))
    z = ca.vertcat(*(hinge_args[name] for name in hinges))
    signs = np.concatenate([np.full(layout.term_sizes[name], HINGE_TERMS[name]) for name in hinges])
    casadi_terms = tuple(name for name in TERMS if name in smooth or name in hinge_args)
    return assemble_problem(
        layout, U, P, S, r_smooth, z, signs, hinge_steps(layout, hinges), residual_column(smooth, hinge_args), S_of_u,
        column_term_rows(layout, casadi_terms), column_term_rows(layout),
        safety_rows_of(config, [SafetyBlock(layout)]) if numpy_safety else None,
        partial(robust_symbols, config, layout) if numpy_safety else None)


def _robust_rows(config: PlannerConfig, layout: ProblemLayout, with_safety: bool) -> tuple:
    """(U, P, S, smooth blocks, hinge arguments, S(U)) of a robust problem on fresh symbols."""
    U = ca.SX.sym("U", layout.num_controls)
    P = ca.SX.sym("P", layout.size)
    S = ca.SX.sym("S", STATE_DIM * layout.steps)
    smooth, hinge_args = build_residual_blocks(config, layout, S, U, P, with_safety=with_safety)
    state0 = P[layout.slices["state0"][0]]
    U_rows = ca.reshape(U, CONTROL_DIM, layout.steps).T
    S_of_u = ca.vertcat(*rollout_symbolic(state0, U_rows, config.step_s, config.wheelbase))
    return U, P, S, smooth, hinge_args, S_of_u


def robust_symbols(config: PlannerConfig, layout: ProblemLayout) -> tuple:
    """(U, P, r(U), S, r(S, U), S(U)) of every row of the robust problem of `layout`."""
    U, P, S, smooth, hinge_args, S_of_u = _robust_rows(config, layout, with_safety=True)
    return every_row_symbols(U, P, S, residual_column(smooth, hinge_args), S_of_u)


def every_row_symbols(U: ca.SX, P: ca.SX, S: ca.SX, r_of_s: ca.SX, S_of_u: ca.SX) -> tuple:
    """(U, P, r(U), S, r(S, U), S(U)) of a residual column r(S, U) [R] and its rollout S(U)."""
    return U, P, ca.Function("r_of_s", [S, U, P], [r_of_s])(S_of_u, U, P), S, r_of_s, S_of_u


def safety_rows_of(config: PlannerConfig, blocks: list[SafetyBlock]) -> SafetyRows:
    """The numpy safety rows of `blocks` with this configuration's smoothing."""
    return SafetyRows.of(blocks, config.margins.smoothing, TERMS.index("safety"))


def assemble_problem(layout, U: ca.SX, P: ca.SX, S: ca.SX, r_smooth: ca.SX, z: ca.SX, signs: np.ndarray,
                     steps: np.ndarray, r_casadi: ca.SX, S_of_u: ca.SX, casadi_term_rows: list[np.ndarray],
                     term_rows: list[np.ndarray], safety_rows: SafetyRows | None = None,
                     build_symbols: Callable[[], tuple] | None = None) -> ProblemFunctions:
    """The Functions of a problem given as expressions of states S [4N], controls U, parameters P:
    the smooth rows r_smooth, the hinge arguments z of the CasADi hinge rows (residual signs *
    max(0, z), each a function of the state at its step of `steps` [Nh], N state steps), the
    column r_casadi of every row CasADi evaluates with the rows of each term in it
    (`casadi_term_rows`), the rollout S_of_u (S as a function of U and P), the rows of each term
    in the every-row column (`term_rows`), and, where CasADi does not hold every row, the rows
    evaluated in numpy (`safety_rows`) and what builds the every-row symbols (`build_symbols`,
    ProblemFunctions; None: r_casadi is every row). `layout` needs `steps` (N), `num_controls` and
    `size` (a ProblemLayout, or contingency_problem's TreeLayout, whose N steps are the branches'
    steps side by side)."""
    N = layout.steps
    # dz/dS_t per hinge row, [4, Nh], grouped by step to keep the Jacobians small.
    gz_cols: list = [None] * len(steps)
    for t in range(N):
        rows = np.flatnonzero(steps == t)
        jt = ca.jacobian(z[rows.tolist()], S[STATE_DIM * t:STATE_DIM * (t + 1)])  # [|rows|, 4]
        for n, i in enumerate(rows):
            gz_cols[i] = jt[n, :].T
    gz = ca.horzcat(*gz_cols) if gz_cols else ca.SX(STATE_DIM, 0)
    full_jz = ca.jacobian(z, S)
    if full_jz.nnz() > ca.densify(gz).numel():
        raise RuntimeError("a hinge row depends on more than one step's state")
    # Condensed Gauss-Newton pieces of the smooth rows, as functions of (S, U, P).
    A = ca.jacobian(r_smooth, S)
    B = ca.jacobian(r_smooth, U)
    At = A.T
    AtA = ca.mtimes(At, A)
    blocks = ca.horzcat(*(AtA[STATE_DIM * t:STATE_DIM * (t + 1), STATE_DIM * t:STATE_DIM * (t + 1)]
                          for t in range(N)))
    if AtA.nnz() != blocks.nnz():
        raise RuntimeError("A^T A is not block-diagonal: a residual touches two steps' states")
    pieces = ca.Function("gn_pieces", [S, U, P],
                         [r_casadi, ca.mtimes(At, r_smooth), ca.mtimes(B.T, r_smooth), blocks,
                          ca.mtimes(At, B), ca.mtimes(B.T, B), z, gz])
    Js = ca.jacobian(S_of_u, U)
    r_u, Atr, Btr, ata_blocks, AtB, BtB, z_u, gz_u = pieces(S_of_u, U, P)
    g_smooth = ca.mtimes(Js.T, Atr) + Btr  # sparse products: cheap in CasADi
    cross = ca.mtimes(Js.T, AtB)
    cost = 0.5 * ca.sumsqr(r_u)
    opts = {"cse": True}
    return ProblemFunctions(
        layout=layout,
        gauss_newton_pieces=ca.Function(
            "gauss_newton_pieces", [U, P],
            [cost, g_smooth, ca.densify(ata_blocks), ca.densify(cross), ca.densify(BtB), ca.densify(Js),
             z_u, ca.densify(gz_u), S_of_u], opts),
        hinge_steps=steps,
        hinge_signs=signs,
        states=ca.Function("states", [U, P], [S_of_u]),
        casadi_cost=ca.Function("casadi_cost", [U, P], [cost, S_of_u], opts),
        casadi_term_costs=ca.Function("casadi_term_costs", [U, P], [term_cost_column(r_u, casadi_term_rows), S_of_u]),
        safety_rows=safety_rows,
        term_rows=tuple(term_rows),
        build_symbols=build_symbols,
        _symbols=(U, P, r_u, S, r_casadi, S_of_u) if build_symbols is None else (),
    )
