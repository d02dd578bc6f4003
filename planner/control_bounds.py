"""The box bounds of a step's controls: the normal range, and the first acceleration within the
jerk bound of the one applied last step (comfort by construction).

Replanning from a new forecast may move the optimum's first acceleration anywhere in the normal
range (from cruising to braking at -4 m/s^2 in one step), and a cost on jerk only prices that
step. So the first acceleration of every plan, fallbacks included, is bounded as a box bound of
the decision variable: |a_0 - a_applied| <= max_jerk dt. Only the emergency stop (recorded as
such) may step. Where the bound would force reversing (an ego braking to rest at its last
applied deceleration), stopping at rest, a = -v / dt, stays allowed.
"""
from __future__ import annotations

import numpy as np

from .config import PlannerConfig
from .dynamics import CONTROL_DIM


def first_acceleration_range(previous: np.ndarray | None, speed: float, config: PlannerConfig
                             ) -> tuple[float, float]:
    """(lowest, highest) first acceleration [m/s^2] of a plan from the applied control `previous`
    [2] (None: unknown, the normal range) at the ego's `speed` [m/s]."""
    lo, hi = config.acceleration_range
    if previous is None or not config.bound_first_acceleration:
        return float(lo), float(hi)
    step = config.max_jerk * config.step_s
    applied = float(previous[0])
    highest = min(hi, max(applied + step, -float(speed) / config.step_s))
    return float(max(lo, applied - step)), float(highest)


def control_bounds(previous: np.ndarray | None, speed: float, config: PlannerConfig
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(lower [2T], upper [2T]) box bounds of the flat control vector (a_0, delta_0, a_1, ...):
    the normal range, the first acceleration within the jerk bound of the applied one."""
    T = config.horizon_steps
    lower = np.tile(np.array(config.control_lower), T)
    upper = np.tile(np.array(config.control_upper), T)
    lower[0], upper[0] = first_acceleration_range(previous, speed, config)
    return lower, upper


def within_bounds(controls: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """controls [T, 2] clipped to the flat bounds lower, upper [2T]."""
    T = len(controls)
    return np.clip(controls, lower.reshape(T, CONTROL_DIM), upper.reshape(T, CONTROL_DIM))
