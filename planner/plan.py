"""`Plan`: what Planner.plan returns (controls, states, costs, how it was found, its checks)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .conflicts import ConflictDecision
from .reference import LaneReference


@dataclass
class Plan:
    controls: np.ndarray  #: [T, 2] acceleration [m/s^2], front-wheel steering [rad]
    states: np.ndarray  #: [T, 4] x, y, psi, v after each step
    costs: dict[str, float]  #: 1/2 ||xi_i C_i||^2 per term (residuals.TERMS)
    total_cost: float
    status: str  #: solver status (solver.py), or why no solve ran
    success: bool  #: the solver converged, its plan was accepted and passed the safety check (fallback None)
    iterations: int
    solve_time_s: float  #: whole plan() call
    solver_time_s: float = 0.0  #: inside the solver (both solves when re-projected)
    #: None (a solution), or one of fallbacks.py's FALLBACK_* names
    fallback: str | None = None
    #: Why a fallback was used, or why an accepted plan is not a success (not converged).
    fallback_reason: str | None = None
    start: str = "initial"  #: the start of the returned solution: "initial", "warm" or "car_following"
    #: The returned plan's box-overlap check against every probable neighbour mode (safety_check.py).
    safety_check_passed: bool = True
    #: [m] smallest predicted box clearance to the modes the check considers (<= 0: overlap)
    min_clearance: float = float("inf")
    conflicts: tuple[ConflictDecision, ...] = ()  #: yield/pass decisions of the returned start
    starts_solved: tuple[str, ...] = ()  #: the starts solved, in order
    projected_gradient: float = float("nan")  #: infinity norm of the projected gradient
    stationarity: float = float("nan")  #: solver.stationarity at the solution (converged: below tolerance)
    notes: tuple[str, ...] = ()  #: input sanitation: dropped modes, masked neighbours
    reference: LaneReference | None = field(default=None, repr=False)
    #: The contingency mode's tree (contingency_planner.ContingencyPlan); None in robust mode, and
    #: where the robust plan was driven instead (no branched neighbour, or the tree failed its check)
    contingency: object | None = field(default=None, repr=False)
