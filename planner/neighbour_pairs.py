"""Neighbour-mode pairs: the safety rows a problem needs, without the rows that are zero whatever the plan.

A slot layout (residuals.ProblemLayout [M slots, K modes]) carries one safety row per (slot, mode,
step, disc): weight 0 for empty slots and modes of p = 0, and, for modes far from the ego, rows no
plan within the control bounds brings into the solver's reach. Such a row is 0 in the cost, its
gradient, its Hessian and in every step's model at every iterate, yet the safety rows are most of
an evaluation. A pair layout [Q pairs, 1 mode] holds only the pairs that matter: pair q is one
(slot, mode), a "neighbour" of one mode with its slot's size and that mode's path and weight.
`pair_params` moves a slot layout's parameter vector onto a pair layout; the optimum is the one
with every row, at a fraction of the evaluation. The robust planner solves on pair layouts
(`PairedProblem`), the contingency planner's branches are pair layouts too.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import PlannerConfig
from .residuals import ProblemFunctions, ProblemLayout
from .solver import CANDIDATE_REACH, ProjectedLevenbergMarquardt, SolveResult

#: Pair layouts are built for pair counts in steps of this many (two neighbours' six modes).
PAIR_CAPACITY_STEP = 12
#: Parameter blocks whose first axis is the step (cut to a shorter layout's steps by pair_params).
STEP_BLOCKS = ("ref_xy", "ref_heading", "ref_curvature", "ref_speed", "ref_arclength", "yield_limit")
#: The parameter blocks indexed by slot (and mode).
NEIGHBOUR_BLOCKS = ("nbr_pos", "nbr_dir", "nbr_sqrt_weight", "nbr_margin")
#: [m] beyond the solver's candidate reach, the distance at which a pair counts as out of reach.
OUT_OF_REACH_MARGIN = 1.0


def pair_capacities(config: PlannerConfig) -> tuple[int, ...]:
    """The pair counts pair layouts are built with, smallest first: multiples of PAIR_CAPACITY_STEP
    and every mode of max_neighbours (the slot layout's largest)."""
    full = config.max_neighbours * config.num_modes
    return tuple(sorted(set(range(PAIR_CAPACITY_STEP, full, PAIR_CAPACITY_STEP)) | {full}))


def pair_capacity_for(config: PlannerConfig, pairs: int) -> int:
    """The smallest pair capacity that holds `pairs` pairs."""
    return next(q for q in pair_capacities(config) if q >= pairs)


def out_of_reach(pos: np.ndarray, margin: np.ndarray, disc_offset: np.ndarray, state0: np.ndarray,
                 accel_lower: np.ndarray | float, accel_upper: np.ndarray | float, step_s: float) -> np.ndarray:
    """[M, K] bool: the modes of neighbour paths pos [M, K, t, 2] (capsule half segment and
    clearance target margin [M, 2]) whose safety rows over those t steps stay, for every control
    sequence whose accelerations lie within accel_lower..accel_upper (scalars or [t], per step),
    farther from activation than the solver ever looks (solver.CANDIDATE_REACH), for an ego of
    disc offsets disc_offset [D] starting at state0 [4]: leaving such a row out changes nothing.

    Bound: the solver's model is explicit Euler without a speed clamp (dynamics.rollout_symbolic),
    so the speed v_i after i steps lies between v0 + dt (a_lo,1 + ... + a_lo,i) and the same sum of
    the upper bounds, |v_i| <= s_i, the larger of the two ends' magnitudes, and the ego centre
    after t steps lies within dt (s_0 + ... + s_{t-1}) of where it is; a disc lies within its
    largest offset o of the centre, and a row's distance to the mode's capsule axis of half length
    h is at least |x0 - p_t| minus those and h. Its argument's gradient is at most w (1 + o) (the
    position's unit part, the heading's o), so it is out of reach where that distance exceeds the
    clearance target by (1 + o) CANDIDATE_REACH + OUT_OF_REACH_MARGIN at every step.
    """
    steps = pos.shape[2]
    offset = float(np.max(np.abs(disc_offset))) if len(disc_offset) else 0.0
    v0, dt = float(state0[3]), float(step_s)
    lower, upper = (np.broadcast_to(np.asarray(a, float), (steps,)) for a in (accel_lower, accel_upper))
    speed = np.maximum(np.abs(v0 + dt * np.concatenate([[0.0], np.cumsum(lower)[:-1]])),
                       np.abs(v0 + dt * np.concatenate([[0.0], np.cumsum(upper)[:-1]])))  # [t] s_0 .. s_{t-1}
    travel = dt * np.cumsum(speed)  # [t] after steps 1..t
    distance = np.linalg.norm(pos - state0[:2], axis=-1) - travel - offset - margin[:, 0, None, None]
    needed = margin[:, 1, None, None] + (1.0 + offset) * CANDIDATE_REACH + OUT_OF_REACH_MARGIN
    return np.all(distance > needed, axis=2)


def pair_params(source: ProblemLayout, params: np.ndarray, target: ProblemLayout, pairs: np.ndarray,
                **blocks: np.ndarray) -> np.ndarray:
    """[P_target] the parameter vector `params` of the slot layout `source` [M slots, K modes] on the
    pair layout `target` [Q pairs, 1 mode]: pair q is (slot, mode) pairs[q] (pairs [n, 2], n <= Q),
    with its slot's margin; pairs n.. are empty (weight 0); step blocks are cut to target.steps;
    `blocks` replace the named blocks (target shapes)."""
    n, steps = len(pairs), target.steps
    if n > target.neighbours:
        raise ValueError(f"{n} neighbour-mode pairs do not fit a pair layout of {target.neighbours}")
    slot, mode = pairs[:, 0], pairs[:, 1]
    values = {}
    for name, shape in target.blocks:
        if name in blocks:
            continue
        value = source.block(params, name)
        if name in STEP_BLOCKS:
            value = value[:steps]
        elif name in NEIGHBOUR_BLOCKS:
            out = np.zeros(shape)
            if name == "nbr_dir":
                out[..., 0] = 1.0  # as an empty slot's
            if name == "nbr_margin":
                out[:n] = value[slot]
            elif name == "nbr_sqrt_weight":
                out[:n, 0] = value[slot, mode]
            else:
                out[:n, 0] = value[slot, mode, :steps]
            value = out
        values[name] = value
    return target.pack(**values, **blocks)


@dataclass
class PairedProblem:
    """A slot layout's problem solved on the pair layout of its pairs that matter.

    Callers keep their parameter vectors in the slot layout `source` (every start, re-projection
    and fallback builds them there); each call moves them onto `problem`'s pair layout, so a cost
    or a solve equals the slot layout's own for every control within the bounds
    `pairs` were chosen under.
    """

    problem: ProblemFunctions  #: on the pair layout [Q pairs, 1 mode]
    solver: ProjectedLevenbergMarquardt  #: on `problem`
    source: ProblemLayout  #: the slot layout the parameters are given in
    pairs: np.ndarray  #: [n, 2] (slot, mode), n <= Q

    def params(self, params: np.ndarray) -> np.ndarray:
        """[P_pair] of the slot layout's params [P]."""
        return pair_params(self.source, params, self.problem.layout, self.pairs)

    def cost(self, u: np.ndarray, params: np.ndarray) -> float:
        return self.solver.cost(u, self.params(params))

    def solve(self, u0: np.ndarray, params: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> SolveResult:
        return self.solver.solve(u0, self.params(params), lower, upper)
