"""nuPlan's driving-direction compliance: how far the ego drives against its lane's direction.

Per step, the distance against the direction is the step's displacement along the lane,
counted where negative (`against_direction_m`); nuPlan sums it over windows of
DIRECTION_WINDOW_S and scores the worst window 1 up to DIRECTION_OK_M, 0.5 up to
DIRECTION_HALF_M and 0 beyond (`driving_direction_score`).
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
