"""nuPlan's six comfort checks on ego trajectories: the one implementation of the signals and
filters, judged against nuPlan's bounds (motion/comfort_bounds.py, which the planner's
constraints also use).

Used by the episode metrics (sim/evaluation/metrics.py, one logged trajectory) and by PDM-Closed's
proposal scoring (sim/loop/policies/pdm_closed/scorer.py, a batch of simulated trajectories). Every function takes
speed and heading as [..., n] arrays (n states at `dt`) and works along the last axis.

nuPlan filters its logged accelerations with a Savitzky-Golay filter (window 8, order 2) and
differentiates with `approximate_derivatives` (Savitzky-Golay, window 5, order 2 for yaw rate;
order 3 and second derivative for yaw acceleration; window 15, order 2 for jerk). We log no
accelerations, so the raw longitudinal acceleration is the derivative of speed and the lateral
one speed x yaw rate (both with the window-5 order-2 derivative), then the same filters as nuPlan.

A Savitzky-Golay filter fits a polynomial to the first and last windows, so near a trajectory's
ends it extrapolates: a smooth ramp at the jerk bound reads 50 % above it there, and a jump in
acceleration just before the first state is not seen at all. The episode metrics therefore filter
the ego's trajectory from FILTER_REACH steps before the policy took over and judge the signals
only from the takeover on (`comfort_extremes(..., judged_from=)`).
"""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from motion.comfort_bounds import (MAX_ABS_JERK, MAX_ABS_LAT_ACCEL, MAX_ABS_LON_JERK, MAX_ABS_YAW_ACCEL,
                                   MAX_ABS_YAW_RATE, MAX_LON_ACCEL, MIN_LON_ACCEL)

#: nuPlan's Savitzky-Golay set-up: (window, polynomial order).
DERIVATIVE_FILTER = (5, 2)  # approximate_derivatives default (yaw rate, our raw accelerations)
YAW_ACCEL_FILTER = (5, 3)  # second derivative of heading
ACCEL_FILTER = (8, 2)  # smoothing of accelerations
JERK_FILTER = (15, 2)  # derivative of the smoothed accelerations
COMFORT_CHECKS = ("lon_accel", "lat_accel", "yaw_rate", "yaw_accel", "lon_jerk", "jerk")
#: The checks bounded in absolute value, with their bound.
ABS_BOUNDS: tuple[tuple[str, float], ...] = (
    ("lat_accel", MAX_ABS_LAT_ACCEL), ("yaw_rate", MAX_ABS_YAW_RATE), ("yaw_accel", MAX_ABS_YAW_ACCEL),
    ("lon_jerk", MAX_ABS_LON_JERK), ("jerk", MAX_ABS_JERK),
)
#: How many samples either side of a step reach its filtered jerk: the cascade of the raw derivative,
#: the acceleration smoothing and the jerk derivative (half a window each).
FILTER_REACH = DERIVATIVE_FILTER[0] // 2 + ACCEL_FILTER[0] // 2 + JERK_FILTER[0] // 2
#: The fewest states the checks need (the highest filter order must stay below the clipped window).
MIN_STATES = YAW_ACCEL_FILTER[1] + 1


def _savgol(y: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay along the last axis, the window clipped to the trajectory length."""
    window = min(window, y.shape[-1])
    if order >= window:
        raise ValueError(f"Savitzky-Golay order {order} needs more than {window} samples")
    return savgol_filter(y, window_length=window, polyorder=order, deriv=deriv, delta=delta, axis=-1)


def comfort_signals(speed: np.ndarray, heading: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The six nuPlan comfort signals, each [..., n], of trajectories with speed, heading [..., n] at dt."""
    psi = np.unwrap(heading, axis=-1)
    yaw_rate = _savgol(psi, *DERIVATIVE_FILTER, deriv=1, delta=dt)
    yaw_accel = _savgol(psi, *YAW_ACCEL_FILTER, deriv=2, delta=dt)
    lon_raw = _savgol(speed, *DERIVATIVE_FILTER, deriv=1, delta=dt)
    lat_raw = speed * yaw_rate
    lon_accel = _savgol(lon_raw, *ACCEL_FILTER)
    lat_accel = _savgol(lat_raw, *ACCEL_FILTER)
    magnitude = _savgol(np.hypot(lon_raw, lat_raw), *ACCEL_FILTER)
    return {
        "lon_accel": lon_accel,
        "lat_accel": lat_accel,
        "yaw_rate": yaw_rate,
        "yaw_accel": yaw_accel,
        "lon_jerk": _savgol(lon_accel, *JERK_FILTER, deriv=1, delta=dt),
        "jerk": _savgol(magnitude, *JERK_FILTER, deriv=1, delta=dt),
    }


def comfort_extremes(signals: dict[str, np.ndarray], judged_from: int = 0) -> dict[str, np.ndarray]:
    """Each check's extreme value over the states from `judged_from` on, [...]: lon_accel_min /
    lon_accel_max and <check>_max_abs (the earlier states are the filters' context only)."""
    n = signals["lon_accel"].shape[-1]
    if not 0 <= judged_from < n:
        raise ValueError(f"judged_from must lie in [0, {n}) for {n} states, got {judged_from}")
    lon = signals["lon_accel"][..., judged_from:]
    out = {"lon_accel_min": lon.min(-1), "lon_accel_max": lon.max(-1)}
    for name, _ in ABS_BOUNDS:
        out[f"{name}_max_abs"] = np.abs(signals[name][..., judged_from:]).max(-1)
    return out


def comfort_passes(extremes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Each check's pass flag, [...] bool, from `comfort_extremes`."""
    out = {"lon_accel": (extremes["lon_accel_min"] >= MIN_LON_ACCEL) & (extremes["lon_accel_max"] <= MAX_LON_ACCEL)}
    for name, bound in ABS_BOUNDS:
        out[name] = extremes[f"{name}_max_abs"] <= bound
    return out


def comfortable(speed: np.ndarray, heading: np.ndarray, dt: float) -> np.ndarray:
    """Whether each trajectory (speed, heading [..., n]) passes all six checks: [...] bool."""
    passes = comfort_passes(comfort_extremes(comfort_signals(speed, heading, dt)))
    return np.logical_and.reduce([passes[c] for c in COMFORT_CHECKS])
