"""nuPlan's driving-direction compliance: how far the ego drives against its lane's direction.

Per step, the distance against the direction is the step's displacement along the lane,
counted where negative (`against_direction_m`); nuPlan sums it over windows of
DIRECTION_WINDOW_S and scores the worst window 1 up to DIRECTION_OK_M, 0.5 up to
DIRECTION_HALF_M and 0 beyond (`driving_direction_score`).

PDM-Closed scores its simulated proposals the way tuplan_garage's scorer does: the distance
driven in one stretch with the centre on no lane of the route (`oncoming_distance_m`), against
the same distances (`oncoming_scores`).
"""
from __future__ import annotations

import numpy as np

#: nuPlan's window [s] and distances [m] against the lane direction: up to OK scores 1, up to HALF 0.5, more 0.
DIRECTION_WINDOW_S = 1.0
DIRECTION_OK_M = 2.0
DIRECTION_HALF_M = 6.0


def against_direction_m(step_xy: np.ndarray, lane_tangents: np.ndarray) -> float:
    """Distance [m] a step's displacement step_xy [2] goes against the lanes of unit tangents
    [n lanes, 2] that hold the ego: against the best-aligned of them, 0 where it goes along."""
    along = lane_tangents @ step_xy  # [n]
    return max(0.0, -float(along.max()))


def driving_direction_score(against_m: np.ndarray, dt: float) -> tuple[float, float]:
    """(score 1 / 0.5 / 0, largest distance [m] against the lane direction in one window) of the
    per-step distances against the direction, against_m [S], at steps of dt [s]."""
    window = max(1, int(round(DIRECTION_WINDOW_S / dt)))
    a = np.asarray(against_m, np.float64)
    sums = np.convolve(a, np.ones(window), mode="valid") if len(a) >= window else np.array([a.sum()])
    worst = float(sums.max()) if sums.size else 0.0
    return (1.0 if worst <= DIRECTION_OK_M else 0.5 if worst <= DIRECTION_HALF_M else 0.0), worst


def oncoming_distance_m(step_m: np.ndarray, oncoming: np.ndarray) -> np.ndarray:
    """PDM-Closed's form (tuplan_garage's PDMScorer): the longest distance [P] driven in one stretch
    of states whose centre lies on no on-route lane, from the distance covered into each state,
    step_m [P, S] (0 for the first), and whether each state is off the route, oncoming [P, S] bool."""
    run = np.cumsum(np.where(oncoming, step_m, 0.0), axis=1)
    base = np.maximum.accumulate(np.where(oncoming, 0.0, run), axis=1)  # the sum where the stretch began
    return (run - base).max(axis=1, initial=0.0)


def oncoming_scores(distance_m: np.ndarray) -> np.ndarray:
    """Driving-direction scores [P] of the longest oncoming stretches distance_m [P] [m]: 1 below
    DIRECTION_OK_M, 0.5 below DIRECTION_HALF_M, else 0."""
    return np.where(distance_m < DIRECTION_OK_M, 1.0, np.where(distance_m < DIRECTION_HALF_M, 0.5, 0.0))
