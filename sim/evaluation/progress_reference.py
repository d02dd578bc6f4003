"""The CLS progress reference of an episode: the free-flow progress along its route at the lanes'
speed limits, computed from its log alone.

nuPlan measures the ego's progress against the human expert's on the same scenario. There is no
expert here; the reference is what a driver alone on the road would make in the same time from the
same start: from the ego's takeover state (arc length s0 and speed v0 on the route), along the
route's centre line, as fast as the lanes' speed limits allow, accelerating at nuPlan's comfort
bound (MAX_LON_ACCEL, 2.40 m/s^2) and braking ahead of a lower limit at its comfort bound
(-MIN_LON_ACCEL, 4.05 m/s^2), for the time the policy was scheduled to drive (the scenario's
steps, or the episode's max_steps, after the takeover), stopping at the route's end.

It depends on the scenario, the seed's takeover state and the route only: it exists for every
seed whatever the grid holds, cannot crash, and is the same for every policy on a seed.
"""
from __future__ import annotations

import math

import numpy as np

from motion.comfort_bounds import MAX_LON_ACCEL, MIN_LON_ACCEL
from motion.polyline import polyline_arclength
from sim.evaluation.road_compliance import road_occupancy

#: The reference's name in experiment files, episode rows (`cls_reference`) and reports.
FREE_FLOW = "free-flow"
#: The free-flow driver's acceleration and braking [m/s^2]: nuPlan's comfort bounds.
FREE_FLOW_ACCELERATION_MPS2 = MAX_LON_ACCEL
FREE_FLOW_DECELERATION_MPS2 = -MIN_LON_ACCEL
#: Spacing of the route points the speed limit is read at [m].
LIMIT_SPACING_M = 2.0


def free_flow_progress(arclength: np.ndarray, limit: np.ndarray, s0: float, v0: float, duration_s: float,
                       dt: float, acceleration: float = FREE_FLOW_ACCELERATION_MPS2,
                       deceleration: float = FREE_FLOW_DECELERATION_MPS2) -> float:
    """Distance [m] a driver alone on the route covers in `duration_s` from arc length `s0` at speed `v0`,
    at most the speed limit `limit` [P] [m/s] at the route's arc lengths `arclength` [P] (ascending),
    speeding up at `acceleration` and slowing for a lower limit ahead at `deceleration`, in steps of `dt`;
    it stops at the route's end. Above the limit at the start, it drops to the limit at once."""
    s_line = np.asarray(arclength, np.float64)
    vmax = np.asarray(limit, np.float64)
    if len(s_line) < 2 or duration_s <= 0.0 or s0 >= s_line[-1]:
        return 0.0
    # Backward pass: the highest speed from which every lower limit ahead can be met at `deceleration`.
    allowed = vmax.copy()
    ds = np.diff(s_line)
    for i in range(len(allowed) - 2, -1, -1):
        allowed[i] = min(allowed[i], math.sqrt(allowed[i + 1] ** 2 + 2.0 * deceleration * ds[i]))
    s, v = float(s0), float(v0)
    for _ in range(int(round(duration_s / dt))):
        cap = float(np.interp(s, s_line, allowed))
        v = min(v, cap)
        v_next = min(v + acceleration * dt, cap)
        s += 0.5 * (v + v_next) * dt
        v = v_next
        if s >= s_line[-1]:
            return float(s_line[-1] - s0)
    return float(s - s0)


def route_speed_limits(log, route: np.ndarray) -> np.ndarray:
    """The speed limit [P] [m/s] of the lane the route's points [P, 2] lie on, read from the log's lanes
    (sim/evaluation/road_compliance.py, the lane aligned with the route there); NaN where none is known."""
    route = np.asarray(route, np.float64)
    step = np.diff(route, axis=0)
    heading = np.arctan2(step[:, 1], step[:, 0])
    heading = np.concatenate([heading, heading[-1:]])
    state = np.column_stack([route, heading, np.zeros(len(route))])
    size = log["vehicle_size"][log.ego].astype(np.float64)
    return road_occupancy(log.lanes, log["lane_width"], log["lane_speed_limit"], state,
                          float(size[0]), float(size[1])).speed_limit


def scheduled_policy_steps(log, takeover_step: int) -> int:
    """The steps the policy was scheduled to drive: the scenario's steps (or the episode's max_steps)
    after `takeover_step`; the logged steps where the scenario is not in the catalogue."""
    from scenarios import SCENARIOS

    scenario = SCENARIOS.get(str(log.meta.get("scenario")))
    total = scenario.steps if scenario is not None else log.num_steps - 1
    max_steps = (log.meta.get("episode_config") or {}).get("max_steps")
    if isinstance(max_steps, int):
        total = min(total, max_steps)
    return max(0, total - int(takeover_step))


def episode_reference_progress(log, s0: float, v0: float, takeover_step: int) -> float | None:
    """The free-flow reference [m] of an episode whose ego took over at `takeover_step` at arc length
    `s0` [m] on its route with speed `v0` [m/s]; None when the log knows no speed limit on the route."""
    route = log["route_line"].astype(np.float64)
    if len(route) < 2:
        return None
    arclength = polyline_arclength(route)
    duration = scheduled_policy_steps(log, takeover_step) * log.step_s
    limits_known = np.asarray(log["lane_speed_limit"], np.float64)
    top = float(np.nanmax(limits_known)) if np.isfinite(limits_known).any() else 0.0
    reach = max(v0, top) * duration + 2.0 * LIMIT_SPACING_M
    keep = (arclength >= s0 - LIMIT_SPACING_M) & (arclength <= s0 + reach)
    index = np.flatnonzero(keep)
    if len(index) < 2:
        return None
    stride = max(1, int(round(LIMIT_SPACING_M / max(float(np.median(np.diff(arclength))), 1e-6))))
    index = np.unique(np.concatenate([index[::stride], index[-1:]]))
    limit = route_speed_limits(log, route[index])
    known = np.isfinite(limit)
    if not known.any():
        return None
    limit = np.interp(arclength[index], arclength[index][known], limit[known])  # gaps: the nearest known
    return free_flow_progress(arclength[index], limit, s0, v0, duration, log.step_s)
