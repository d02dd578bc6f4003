"""nuPlan's speed-limit compliance: the ego's speed above its lane's limit, scaled by
MAX_OVERSPEED_MPS (an excess of that much, held throughout, scores 0).

`speed_limit_compliance` is the episode metrics' time integral of the excess over one logged
trajectory (steps without a known limit left out). PDM-Closed's scorer has no speed-limit term
(its proposals' target speeds are fractions of the limit). The limits are the lanes' own, which
every lane of our scenes carries (sim/scene/lanes.py `assign_speed_limits`: highway-env's where it
sets one, 50 km/h on the roundabout's approaches, the road-design curve speed on the ring and the
junctions' turns).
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

