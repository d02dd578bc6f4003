"""Problem building: the step's box-bounded least-squares problem and its parameter vector.

`ProblemInstance` holds everything one `Planner.plan` call solves on: the sized CasADi problem
and its solver, the sanitised neighbours and the slots they fill, their directions of motion,
the corridor occupancy the yield decisions read, and the starts (starts.py, decisions.py).
`pack_params` fills the parameter vector of residuals.ProblemLayout for one start.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import SAFETY_DIPP_CLOSEST_AHEAD, PlannerConfig
from .conflicts import CorridorOccupancy
from .dynamics import CONTROL_DIM
from .neighbour_pairs import PairedProblem
from .planning_input import SanitisedNeighbours
from .reference import CentreLine, LaneReference, lane_reference, reference_speed, speed_limit_at
from .residuals import ProblemFunctions, weight_vector
from .solver import ProjectedLevenbergMarquardt, SolveResult

#: Floor of a step's displacement norm when it is made a unit direction (no division by zero).
DIRECTION_NORM_FLOOR = 1e-300


@dataclass
class ProblemInstance:
    """One step's box-bounded least-squares problem: min 1/2 ||r(U, params)||^2, lower <= U <= upper.

    U is the flat [2T] control vector (a_0, delta_0, a_1, ...); `residual_vector(U, instance)`
    evaluates r, so any solver (scipy.optimize.least_squares in the tests) can solve the
    very problem the planner solves.
    """

    problem: ProblemFunctions  #: of the smallest size holding the selected neighbours (PlannerConfig.problem_sizes)
    solver: ProjectedLevenbergMarquardt  #: on `problem`
    params: np.ndarray  #: [P] (residuals.ProblemLayout)
    lower: np.ndarray  #: [2T]
    upper: np.ndarray  #: [2T]
    state0: np.ndarray  #: [4]
    initial: np.ndarray  #: [T, 2] inverse-kinematics plan
    warm: np.ndarray | None  #: [T, 2] previous plan shifted, or None
    reference: LaneReference  #: of the first start solved (the cheapest)
    line: np.ndarray  #: [P', 2] the reference line without repeated points
    centre: CentreLine  #: `line` prepared for the projections
    raw_line: np.ndarray  #: [P, 2] as given (speed_limit may have one value per point)
    speed_limit: float | np.ndarray
    previous_control: np.ndarray | None
    ego_size: tuple[float, float]
    neighbours: SanitisedNeighbours
    slots: list  #: (neighbour index, per-mode weight [K]) of each occupied slot
    notes: tuple[str, ...]
    directions: np.ndarray = None  #: [M, K, T, 2] unit heading of every sanitised neighbour mode
    occupancy: CorridorOccupancy | None = None
    ego_arclength: float = 0.0  #: the ego centre's arc length on `line`
    #: [T] the desired speed of the car-following start: the speed limit where the ego would be at
    #: constant speed (starts.car_following_controls)
    following_speed: np.ndarray | None = None
    #: Per start, cheapest first: name -> starts.Start (its controls, problem, reference, decisions, cost).
    starts: dict = field(default_factory=dict)
    #: slot_blocks of this instance, computed once (None: pack_params computes them)
    neighbour_blocks: dict | None = None
    #: `problem` on the pairs that matter (neighbour_pairs.py): every cost and solve of the robust
    #: plan; None: `problem` itself
    paired: PairedProblem | None = None

    def cost(self, u: np.ndarray, params: np.ndarray) -> float:
        """1/2 ||r(u)||^2 of the slot layout's params [P] for u within lower / upper, on the paired
        problem where there is one."""
        return (self.solver if self.paired is None else self.paired).cost(u, params)

    def solve(self, u0: np.ndarray, params: np.ndarray) -> SolveResult:
        """The solver's solution from u0 of the slot layout's params [P], within lower / upper."""
        if self.paired is None:
            return self.solver.solve(u0, params, self.lower, self.upper)
        return self.paired.solve(u0, params, self.lower, self.upper)


def residual_vector(U: np.ndarray, instance: ProblemInstance) -> np.ndarray:
    """r(U) [R] of the instance's problem (residuals.TERMS order); U is [2T] or [T, 2]."""
    return np.array(instance.problem.residual(np.asarray(U, dtype=float).reshape(-1), instance.params)).ravel()


def residual_jacobian(U: np.ndarray, instance: ProblemInstance) -> np.ndarray:
    """dr/dU [R, 2T] of the instance's problem."""
    return np.array(instance.problem.jacobian(np.asarray(U, dtype=float).reshape(-1), instance.params))


def total_cost(U: np.ndarray, instance: ProblemInstance) -> float:
    """1/2 ||r(U)||^2."""
    return float(instance.problem.cost(np.asarray(U, dtype=float).reshape(-1), instance.params))


def select_neighbours(nb: SanitisedNeighbours, ego_path: np.ndarray, line: CentreLine, state0: np.ndarray,
                      config: PlannerConfig) -> list[tuple[int, np.ndarray]]:
    """(neighbour index, per-mode weight [K]) for each occupied slot: every valid neighbour, the
    `max_neighbours` nearest to `ego_path` [T, 2] where there are more (or DIPP's closest car ahead
    in the corridor, by PlannerConfig.safety_selection)."""
    idx = np.flatnonzero(nb.valid)
    if len(idx) == 0:
        return []
    if config.safety_selection == SAFETY_DIPP_CLOSEST_AHEAD:
        top = np.argmax(nb.probs[idx], axis=1)
        start = nb.traj[idx, top, 0]  # [m, 2] top mode's first step
        both = lane_reference(line, np.vstack([state0[None, :2], start]))
        s_ego, s_nbr, l_nbr = both.arclength[0], both.arclength[1:], both.lateral[1:]
        ahead = (s_nbr > s_ego) & (np.abs(l_nbr) <= config.dipp_corridor_half_width)
        if not np.any(ahead):
            return []
        j = int(np.argmin(np.where(ahead, s_nbr, np.inf)))
        w = np.zeros(config.num_modes)
        w[top[j]] = 1.0
        return [(int(idx[j]), w)]
    if len(idx) > config.max_neighbours:
        d = np.linalg.norm(nb.traj[idx] - ego_path[None, None], axis=3)  # [m, K, T]
        d = np.where(nb.probs[idx][:, :, None] > 0, d, np.inf).min(axis=(1, 2))
        idx = idx[np.argsort(d, kind="stable")[:config.max_neighbours]]
    return [(int(j), nb.probs[j]) for j in idx]


def motion_directions(traj: np.ndarray, headings: np.ndarray, line: CentreLine, min_motion: float) -> np.ndarray:
    """[S, K, T, 2] unit directions of motion of the predicted modes traj [S, K, T, 2].

    From central differences where a mode moves more than min_motion per step; elsewhere
    that mode's nearest moving step, else the neighbour's given heading (headings [S], NaN
    where unknown), else the centre line's heading at the neighbour (a car standing in a
    lane is aligned with it).
    """
    S, K, T, _ = traj.shape
    diff = np.gradient(traj, axis=2) if T > 1 else np.zeros_like(traj)
    norm = np.linalg.norm(diff, axis=3)  # [S, K, T]
    moving = norm > min_motion
    steps = np.arange(T)
    # Index of the nearest moving step of each mode (ties to the earlier one).
    distance = np.abs(steps[:, None] - steps[None, :])  # [T, T]
    gap = np.where(moving[:, :, None, :], distance, T + 1)  # [S, K, T, T]
    nearest = gap.argmin(axis=3)  # [S, K, T]
    chosen = np.take_along_axis(diff, nearest[..., None], axis=2)
    chosen_norm = np.take_along_axis(norm, nearest, axis=2)
    out = chosen / np.maximum(chosen_norm, DIRECTION_NORM_FLOOR)[..., None]
    for s, k in zip(*np.nonzero(~moving.any(axis=2))):  # modes that never move
        psi = float(headings[s])
        if not np.isfinite(psi):
            psi = float(lane_reference(line, traj[s, k, :1]).heading[0])
        out[s, k] = (np.cos(psi), np.sin(psi))
    return out


def ego_disc_offsets(ego_size: tuple[float, float], discs: int) -> np.ndarray:
    """[D] centres along the ego's axis of D equal discs covering its box (each covers L / D of it)."""
    length = ego_size[0]
    return -0.5 * length + length / discs * (np.arange(discs) + 0.5)


def ego_disc_radius(ego_size: tuple[float, float], discs: int) -> float:
    """The radius of those discs: the half diagonal of an L / D x W piece of the box."""
    return float(np.hypot(0.5 * ego_size[0] / discs, 0.5 * ego_size[1]))


def reference_blocks(inst: ProblemInstance, ref: LaneReference, speed_cap: np.ndarray, config: PlannerConfig
                     ) -> dict[str, np.ndarray]:
    """The parameter blocks that depend on the lane reference points (re-projection changes only these)."""
    limit = speed_limit_at(inst.raw_line, inst.speed_limit, ref.arclength)
    v_ref = np.minimum(reference_speed(limit, ref.curvature, config.max_lateral_acceleration), speed_cap)
    return dict(ref_xy=ref.points, ref_heading=ref.heading, ref_curvature=ref.curvature, ref_speed=v_ref,
                ref_arclength=ref.arclength)


def slot_blocks(inst: ProblemInstance, config: PlannerConfig) -> dict[str, np.ndarray]:
    """The neighbour blocks of the parameter vector, the same for every start: the neighbours'
    paths nbr_pos and directions nbr_dir [M, K, T, 2] in their slots, sqrt(p) nbr_sqrt_weight
    [M, K], capsule half segment and clearance target nbr_margin [M, 2]."""
    nb, layout = inst.neighbours, inst.problem.layout
    T, M, K, D = layout.steps, layout.neighbours, layout.modes, layout.discs
    pos = np.zeros((M, K, T, 2))
    direction = np.zeros((M, K, T, 2))
    direction[..., 0] = 1.0
    sqrt_w = np.zeros((M, K))
    margin = np.zeros((M, 2))
    disc_r = ego_disc_radius(inst.ego_size, D)
    for slot, (j, w) in enumerate(inst.slots):
        pos[slot] = nb.traj[j]
        direction[slot] = inst.directions[j]
        sqrt_w[slot] = np.sqrt(w)
        length, width = nb.size[j]
        margin[slot] = (0.5 * max(length - width, 0.0), disc_r + 0.5 * width + config.margins.footprint_buffer)
    return dict(nbr_pos=pos, nbr_dir=direction, nbr_sqrt_weight=sqrt_w, nbr_margin=margin)


def pack_params(inst: ProblemInstance, ref: LaneReference, yield_limit: np.ndarray, speed_cap: np.ndarray,
                config: PlannerConfig) -> np.ndarray:
    """[P] the parameter vector of one start's problem: its lane reference, yield limits [T] and
    speed cap [T], the neighbours in their slots, the weights."""
    previous = inst.previous_control
    return inst.problem.layout.pack(
        state0=inst.state0,
        previous_control=np.zeros(CONTROL_DIM) if previous is None else previous,
        previous_valid=np.array([0.0 if previous is None else 1.0]),
        **reference_blocks(inst, ref, speed_cap, config),
        ego_disc_offset=ego_disc_offsets(inst.ego_size, inst.problem.layout.discs),
        **(slot_blocks(inst, config) if inst.neighbour_blocks is None else inst.neighbour_blocks),
        yield_limit=yield_limit, weights=weight_vector(config))
