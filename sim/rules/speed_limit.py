"""nuPlan's speed-limit compliance: the ego's speed above its lane's limit, scaled by
MAX_OVERSPEED_MPS (an excess of that much, held throughout, scores 0).

Two forms: `speed_limit_compliance`, the episode metrics' time integral of the excess over one
logged trajectory (steps without a known limit left out), and `overspeed_scores`, PDM-Closed's
mean excess of each simulated proposal.
"""
from __future__ import annotations

import numpy as np

#: nuPlan's speed-limit compliance: excess speed that, held the whole time, scores 0 [m/s].
MAX_OVERSPEED_MPS = 2.23


def speed_limit_compliance(speed: np.ndarray, limit: np.ndarray, dt: float) -> float | None:
    """1 - integral of max(0, |v| - limit) dt / (MAX_OVERSPEED_MPS x duration), floored at 0, of
    speeds and limits [S] [m/s] at steps of dt [s]; None if no limit is known (NaN limits)."""
    known = np.isfinite(limit)
    if not known.any():
        return None
    excess = np.clip(np.abs(speed[known]) - limit[known], 0.0, None)
    duration = max(len(speed) * dt, dt)
    return float(max(0.0, 1.0 - excess.sum() * dt / (MAX_OVERSPEED_MPS * duration)))


def overspeed_scores(speed: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """1 - mean max(0, v - limit) / MAX_OVERSPEED_MPS, clipped to [0, 1], of trajectories'
    speeds and limits [P, S] [m/s] -> [P]."""
    return np.clip(1.0 - np.maximum(speed - limit, 0.0).mean(1) / MAX_OVERSPEED_MPS, 0.0, 1.0)
