"""nuPlan's six comfort checks on ego trajectories: the one implementation of the signals and
filters, judged against nuPlan's bounds (motion/comfort_bounds.py, which the planner's
constraints also use).

Used by the episode metrics (sim/evaluation/metrics.py, one logged trajectory) and by PDM-Closed's
proposal scoring (sim/loop/policies/pdm_closed/scorer.py, a batch of simulated trajectories). Every function takes
speed and heading as [..., n] arrays (n states at `dt`) and works along the last axis.

nuPlan filters the accelerations its states carry with a Savitzky-Golay filter (window 8, order 2;
`extract_ego_acceleration`) and differentiates with `approximate_derivatives` (Savitzky-Golay,
window 5, order 2 for the yaw rate from the heading; order 3 and second derivative for the yaw
acceleration; window 15, order 2 for the jerks, from the filtered accelerations). Two entries:
- `comfort_signals_from_acceleration`: the accelerations the ego realised at each state (the
  episode log records them, sim/loop/episode.py), filtered exactly as nuPlan filters its states';
  what the episode metrics use;
- `comfort_signals`: speed and heading only (PDM-Closed's simulated proposals, logs without the
  realised accelerations): the raw longitudinal acceleration is the derivative of speed and the
  lateral one speed x yaw rate (both with the window-5 order-2 derivative), then the same filters.
  The derivative smooths a step before the filter sees it, so this path reads steps more leniently
  (a braking step from 0 to -4.0 m/s^2 reads -4.11 m/s^2 here, -4.375 from the realised one).

What the filters do at a step: the window-8 order-2 fit overshoots a step in acceleration by
about 9 % of its height (0 -> -4.0 reads -4.375, 0 -> -3.8 reads -4.156), so a step to anything
below about -3.70 m/s^2 fails the -4.05 bound, while the same plateau entered at a jerk of
4 m/s^3 reads -4.0375 and passes. The jerk filter (window 15) spreads a step over 15 states.

At a trajectory's ends a Savitzky-Golay filter fits one polynomial to the first and the last
windows (scipy's "interp" mode, as nuPlan runs it), so there it extrapolates: a smooth ramp at
the jerk bound reads 50 % above it, and a jump in acceleration just before the first state is
not seen at all. The episode metrics therefore filter the ego's trajectory from FILTER_REACH
states before the policy took over and judge the signals only from the takeover on
(`comfort_extremes(..., judged_from=)`); an episode's last states are judged as filtered.
"""
from __future__ import annotations

import numpy as np
from scipy.signal import savgol_filter

from motion.comfort_bounds import (MAX_ABS_JERK, MAX_ABS_LAT_ACCEL, MAX_ABS_LON_JERK, MAX_ABS_YAW_ACCEL,
                                   MAX_ABS_YAW_RATE, MAX_LON_ACCEL, MIN_LON_ACCEL)

#: nuPlan's Savitzky-Golay set-up: (window, polynomial order).
DERIVATIVE_FILTER = (5, 2)  # approximate_derivatives default (yaw rate; raw accelerations from speed)
YAW_ACCEL_FILTER = (5, 3)  # second derivative of heading
ACCEL_FILTER = (8, 2)  # smoothing of accelerations
JERK_FILTER = (15, 2)  # derivative of the smoothed accelerations
COMFORT_CHECKS = ("lon_accel", "lat_accel", "yaw_rate", "yaw_accel", "lon_jerk", "jerk")
#: The checks bounded in absolute value, with their bound.
ABS_BOUNDS: tuple[tuple[str, float], ...] = (
    ("lat_accel", MAX_ABS_LAT_ACCEL), ("yaw_rate", MAX_ABS_YAW_RATE), ("yaw_accel", MAX_ABS_YAW_ACCEL),
    ("lon_jerk", MAX_ABS_LON_JERK), ("jerk", MAX_ABS_JERK),
)
#: How many samples either side of a step reach its filtered jerk: the cascade of the raw derivative
#: (speed path only), the acceleration smoothing and the jerk derivative (half a window each).
FILTER_REACH = DERIVATIVE_FILTER[0] // 2 + ACCEL_FILTER[0] // 2 + JERK_FILTER[0] // 2
#: The fewest states the checks need (the highest filter order must stay below the clipped window).
MIN_STATES = YAW_ACCEL_FILTER[1] + 1


def _savgol(y: np.ndarray, window: int, order: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    """Savitzky-Golay along the last axis, the window clipped to the trajectory length."""
    window = min(window, y.shape[-1])
    if order >= window:
        raise ValueError(f"Savitzky-Golay order {order} needs more than {window} samples")
    return savgol_filter(y, window_length=window, polyorder=order, deriv=deriv, delta=delta, axis=-1)


def comfort_signals_from_acceleration(lon_accel: np.ndarray, lat_accel: np.ndarray, heading: np.ndarray,
                                      dt: float) -> dict[str, np.ndarray]:
    """The six nuPlan comfort signals, each [..., n], from the accelerations the states carry,
    lon_accel, lat_accel [..., n] [m/s^2] (raw, as realised), and their heading [..., n] at dt."""
    psi = np.unwrap(heading, axis=-1)
    lon = _savgol(lon_accel, *ACCEL_FILTER)
    magnitude = _savgol(np.hypot(lon_accel, lat_accel), *ACCEL_FILTER)
    return {
        "lon_accel": lon,
        "lat_accel": _savgol(lat_accel, *ACCEL_FILTER),
        "yaw_rate": _savgol(psi, *DERIVATIVE_FILTER, deriv=1, delta=dt),
        "yaw_accel": _savgol(psi, *YAW_ACCEL_FILTER, deriv=2, delta=dt),
        "lon_jerk": _savgol(lon, *JERK_FILTER, deriv=1, delta=dt),
        "jerk": _savgol(magnitude, *JERK_FILTER, deriv=1, delta=dt),
    }


def comfort_signals(speed: np.ndarray, heading: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The six nuPlan comfort signals, each [..., n], of trajectories with speed, heading [..., n] at dt:
    the raw accelerations from the speed and heading derivatives, then nuPlan's filters."""
    psi = np.unwrap(heading, axis=-1)
    yaw_rate = _savgol(psi, *DERIVATIVE_FILTER, deriv=1, delta=dt)
    lon_raw = _savgol(speed, *DERIVATIVE_FILTER, deriv=1, delta=dt)
    return comfort_signals_from_acceleration(lon_raw, speed * yaw_rate, heading, dt)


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
