"""The residuals xi_i C_i of paper eq. 34 as one CasADi graph, and the Functions built from it.

Decision variables U: [2T] = (a_0, delta_0, a_1, delta_1, ...). Everything that varies
from call to call is in one parameter vector P (layout: `ProblemLayout`), so the graph
is built once per planner. Residual blocks, in order (TERMS):
    acceleration          w_a a_t                                   [T]
    jerk                  w_j (a_t - a_{t-1}) / dt                 [T] (t = 0 against the applied control)
    steering              w_d delta_t                               [T]
    steering_rate         w_dr (delta_t - delta_{t-1}) / dt        [T]
    lateral_acceleration  w_lat v_{t-1}^2 sin(beta_t) / (L/2)      [T] (v times yaw rate)
    lane_lateral          w_l (2 l - k (s^2 + l^2)) / (1 + sqrt(q)) [T] distance to the osculating circle
    lane_heading          w_h sin(psi - psi_r - atan2(k s, 1 - k l)) [T]
    speed                 w_v (v_t - v_ref,t)                       [T]
    nonnegative_speed     w_0 min(0, v_t)                           [T] (stiff: v >= 0)
    safety                w_s sqrt(p_jk) max(0, m_lon - d_jkt)      [M K T]
with (s, l) the step's position in the reference point's frame,
q = 1 - 2 k l + k^2 (s^2 + l^2) (notes/planner.md), and d the ellipse-scaled smooth
distance to neighbour j's mode k at step t (config.SafetyMargins).

The condensed Gauss-Newton Function (notes/planner.md): with r(S, U), A = dr/dS,
B = dr/dU, Js = dS/dU through the rollout,
    g = Js^T A^T r + B^T r,   H = Js^T (A^T A) Js + Js^T A^T B + B^T A Js + B^T B,
where A^T A is block-diagonal (every residual touches one step's state), so H costs
far fewer operations than forming J = A Js + B and J^T J.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import PlannerConfig
from .dynamics import CONTROL_DIM, STATE_DIM, rollout_symbolic

TERMS = (
    "acceleration", "jerk", "steering", "steering_rate", "lateral_acceleration",
    "lane_lateral", "lane_heading", "speed", "nonnegative_speed", "safety",
)


@dataclass(frozen=True)
class ProblemLayout:
    """Sizes and the packing of the parameter vector P."""

    steps: int  #: T
    neighbours: int  #: M slots
    modes: int  #: K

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
            ("nbr_pos", (m, k, t, 2)),  # predicted neighbour centres
            ("nbr_dir", (m, k, t, 2)),  # unit direction of motion (cos, sin)
            ("nbr_sqrt_weight", (m, k)),  # sqrt(probability * valid)
            ("nbr_margin", (m, 2)),  # longitudinal semi-axis [m], lon / lat axis ratio
        )

    @property
    def num_controls(self) -> int:
        return CONTROL_DIM * self.steps

    @property
    def slices(self) -> dict[str, tuple[slice, tuple[int, ...]]]:
        out, at = {}, 0
        for name, shape in self.blocks:
            size = int(np.prod(shape))
            out[name] = (slice(at, at + size), shape)
            at += size
        return out

    @property
    def size(self) -> int:
        return sum(int(np.prod(shape)) for _, shape in self.blocks)

    @property
    def term_sizes(self) -> dict[str, int]:
        sizes = {name: self.steps for name in TERMS}
        sizes["safety"] = self.neighbours * self.modes * self.steps
        return sizes

    def pack(self, **arrays: np.ndarray) -> np.ndarray:
        """One float64 parameter vector from every block (C order within a block)."""
        out = np.zeros(self.size)
        slices = self.slices
        missing = set(slices) - set(arrays)
        if missing:
            raise ValueError(f"ProblemLayout.pack is missing blocks {sorted(missing)}")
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


def build_residuals(config: PlannerConfig, layout: ProblemLayout, states: ca.SX, controls_flat: ca.SX,
                    params: ca.SX) -> ca.SX:
    """Residual column [R] as an expression of states [4T], controls [2T] and parameters [P]."""
    T, M, K = layout.steps, layout.neighbours, layout.modes
    w = config.weights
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
    nbr_pos = _block(params, layout, "nbr_pos")  # C order [M, K, T, 2]
    nbr_dir = _block(params, layout, "nbr_dir")
    nbr_w = _block(params, layout, "nbr_sqrt_weight")  # [M, K]
    nbr_margin = _block(params, layout, "nbr_margin")  # [M, 2]

    a, delta = U[0, :].T, U[1, :].T  # [T]
    x, y, psi, v = S[0, :].T, S[1, :].T, S[2, :].T, S[3, :].T
    a_prev = ca.vertcat(prev_u[0], a[:-1])
    d_prev = ca.vertcat(prev_u[1], delta[:-1])
    first_mask = ca.vertcat(prev_ok, ca.DM.ones(T - 1))
    v_start = ca.vertcat(state0[3], v[:-1])  # speed at the start of each step
    beta = ca.atan(0.5 * ca.tan(delta))

    blocks = {
        "acceleration": w.acceleration * a,
        "jerk": w.jerk * first_mask * (a - a_prev) / dt,
        "steering": w.steering * delta,
        "steering_rate": w.steering_rate * first_mask * (delta - d_prev) / dt,
        "lateral_acceleration": w.lateral_acceleration * v_start ** 2 * ca.sin(beta) / half_l,
    }
    # Lane adherence, exact on the osculating circle (notes/planner.md).
    c_r, s_r = ca.cos(ref_psi), ca.sin(ref_psi)
    dx, dy = x - ref_xy[0, :].T, y - ref_xy[1, :].T
    s_loc = c_r * dx + s_r * dy
    l_loc = -s_r * dx + c_r * dy
    rho2 = s_loc ** 2 + l_loc ** 2
    q = 1 - 2 * ref_k * l_loc + ref_k ** 2 * rho2
    blocks["lane_lateral"] = w.lane_lateral * (2 * l_loc - ref_k * rho2) / (1 + ca.sqrt(q))
    blocks["lane_heading"] = w.lane_heading * ca.sin(psi - ref_psi - ca.atan2(ref_k * s_loc, 1 - ref_k * l_loc))
    blocks["speed"] = w.speed * (v - ref_v)
    blocks["nonnegative_speed"] = w.nonnegative_speed * ca.fmin(0, v)

    eps2 = config.margins.smoothing ** 2
    safety = []
    for j in range(M):
        m_lon, ratio = nbr_margin[2 * j], nbr_margin[2 * j + 1]
        for k in range(K):
            weight = w.safety * nbr_w[j * K + k]
            base = (j * K + k) * T * 2
            for t in range(T):
                i = base + 2 * t
                ddx, ddy = x[t] - nbr_pos[i], y[t] - nbr_pos[i + 1]
                c, s = nbr_dir[i], nbr_dir[i + 1]
                lon = c * ddx + s * ddy
                lat = -s * ddx + c * ddy
                dist = ca.sqrt(lon ** 2 + (ratio * lat) ** 2 + eps2)
                safety.append(weight * ca.fmax(0, m_lon - dist))
    blocks["safety"] = ca.vertcat(*safety) if safety else ca.SX(0, 1)
    return ca.vertcat(*(blocks[name] for name in TERMS))


@dataclass
class ProblemFunctions:
    """CasADi Functions of (U [2T], P) built once per planner."""

    layout: ProblemLayout
    residual: ca.Function  #: (U, P) -> r [R]
    #: (U, P) -> cost [1], A^T r [4T], B^T r [2T], A^T A blocks [4, 4T], A^T B [4T, 2T],
    #: B^T B [2T, 2T], Js [4T, 2T]: the condensed Gauss-Newton pieces (assemble_gauss_newton)
    gauss_newton_pieces: ca.Function
    cost: ca.Function  #: (U, P) -> cost [1]
    term_costs: ca.Function  #: (U, P) -> [len(TERMS)] 1/2 ||r_i||^2 per term
    states: ca.Function  #: (U, P) -> S [4T]
    _symbols: tuple = ()  #: (U, P, r, SX cost, SX g, SX H), for the Functions built on first use
    _jacobian: ca.Function | None = None
    _gauss_newton: ca.Function | None = None

    @property
    def jacobian(self) -> ca.Function:
        """(U, P) -> J [R, 2T] dense, for the scipy reference; built on first use (seconds)."""
        if self._jacobian is None:
            U, P, r = self._symbols[:3]
            self._jacobian = ca.Function("jacobian", [U, P], [ca.densify(ca.jacobian(r, U))])
        return self._jacobian

    @property
    def gauss_newton(self) -> ca.Function:
        """(U, P) -> cost, g [2T], H [2T, 2T] with H assembled symbolically (for sqpmethod's hess_lag).

        The planner's own solver assembles H in numpy from `gauss_newton_pieces` instead:
        the symbolic assembly triples the instruction count.
        """
        if self._gauss_newton is None:
            U, P, _, cost, g, H = self._symbols
            self._gauss_newton = ca.Function("gauss_newton", [U, P], [cost, g, ca.densify(H)], {"cse": True})
        return self._gauss_newton


def assemble_gauss_newton(atr: np.ndarray, btr: np.ndarray, ata_blocks: np.ndarray, atb: np.ndarray,
                          btb: np.ndarray, js: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """g [2T] and H [2T, 2T] from the condensed pieces (module docstring).

    ata_blocks [4, 4T] holds the T diagonal 4x4 blocks of A^T A side by side; js is [4T, 2T].
    """
    T = ata_blocks.shape[1] // STATE_DIM
    blocks = ata_blocks.reshape(STATE_DIM, T, STATE_DIM).transpose(1, 0, 2)  # [T, 4, 4]
    js_t = js.reshape(T, STATE_DIM, -1)  # [T, 4, 2T]
    ata_js = np.einsum("tij,tjk->tik", blocks, js_t).reshape(T * STATE_DIM, -1)  # [4T, 2T]
    cross = js.T @ atb
    H = js.T @ ata_js + cross + cross.T + btb
    g = js.T @ atr + btr
    return g, H


def build_problem(config: PlannerConfig, neighbours: int | None = None) -> ProblemFunctions:
    """Build the symbolic problem and its Functions (seconds for 10 neighbours x 6 modes)."""
    layout = ProblemLayout(steps=config.horizon_steps,
                           neighbours=config.max_neighbours if neighbours is None else neighbours,
                           modes=config.num_modes)
    T = layout.steps
    U = ca.SX.sym("U", layout.num_controls)
    P = ca.SX.sym("P", layout.size)
    S = ca.SX.sym("S", STATE_DIM * T)
    r_of_s = build_residuals(config, layout, S, U, P)
    # Condensed Gauss-Newton pieces as functions of (S, U, P).
    A = ca.jacobian(r_of_s, S)
    B = ca.jacobian(r_of_s, U)
    At = A.T
    AtA = ca.mtimes(At, A)
    blocks = ca.horzcat(*(AtA[STATE_DIM * t:STATE_DIM * (t + 1), STATE_DIM * t:STATE_DIM * (t + 1)]
                          for t in range(T)))
    if AtA.nnz() != blocks.nnz():
        raise RuntimeError("A^T A is not block-diagonal: a residual touches two steps' states")
    pieces = ca.Function("gn_pieces", [S, U, P],
                         [r_of_s, ca.mtimes(At, r_of_s), ca.mtimes(B.T, r_of_s), blocks,
                          ca.mtimes(At, B), ca.mtimes(B.T, B), AtA])
    state0 = P[layout.slices["state0"][0]]
    U_rows = ca.reshape(U, CONTROL_DIM, T).T
    S_of_u = ca.vertcat(*rollout_symbolic(state0, U_rows, config.step_s, config.wheelbase))
    Js = ca.jacobian(S_of_u, U)
    r_u, Atr, Btr, ata_blocks, AtB, BtB, AtA_u = pieces(S_of_u, U, P)
    cost = 0.5 * ca.sumsqr(r_u)
    cross = ca.mtimes(Js.T, AtB)
    H = ca.mtimes(ca.mtimes(Js.T, AtA_u), Js) + cross + cross.T + BtB
    g = ca.mtimes(Js.T, Atr) + Btr
    sizes = layout.term_sizes
    term_list, at = [], 0
    for name in TERMS:
        n = sizes[name]
        term_list.append(0.5 * ca.sumsqr(r_u[at:at + n]) if n else ca.SX(0))
        at += n
    opts = {"cse": True}
    return ProblemFunctions(
        layout=layout,
        residual=ca.Function("residual", [U, P], [r_u]),
        gauss_newton_pieces=ca.Function(
            "gauss_newton_pieces", [U, P],
            [cost, Atr, Btr, ca.densify(ata_blocks), ca.densify(AtB), ca.densify(BtB), ca.densify(Js)], opts),
        cost=ca.Function("cost", [U, P], [cost], opts),
        term_costs=ca.Function("term_costs", [U, P], [ca.vertcat(*term_list)]),
        states=ca.Function("states", [U, P], [S_of_u]),
        _symbols=(U, P, r_u, cost, g, H),
    )
