"""Fallbacks: the plan driven when no solution passed the safety check.

Tried in order, each clipped to the normal bounds: the previous plan shifted, inverse kinematics
of the ego's prediction, car following, braking in lane; the first that is finite, not
reversing and passes the check is driven. Else the emergency stop in lane at
PlannerConfig.emergency_deceleration, where it lowers the predicted impact speed (the closing
speed at the first overlap) by `emergency_min_impact_speed_gain`; otherwise (a car predicted to
run into an ego that has stopped, or into its side from behind) the normal-bounds plan with
the lowest impact speed.
"""
from __future__ import annotations

import numpy as np

from motion.polyline import polyline_arclength

from .config import PlannerConfig
from .conflicts import nearest_conflict_limit
from .decisions import impact_speed, safety_check, speed_floor
from .dynamics import CONTROL_DIM, rollout
from .initial_plan import braking_in_lane
from .problem import ProblemInstance
from .safety_check import CheckResult
from .starts import START_CAR_FOLLOWING, car_following_controls, steering_of

#: Fallbacks in the order they are tried.
FALLBACK_PREVIOUS = "previous_shifted"
FALLBACK_INITIAL = "initial_clipped"
FALLBACK_CAR_FOLLOWING = "car_following"
FALLBACK_BRAKE = "brake_in_lane"
#: The last resort, beyond the normal acceleration range: braking at PlannerConfig.emergency_deceleration.
FALLBACK_EMERGENCY = "emergency_stop"
#: Every plan overlaps and the emergency stop would not lower the predicted impact speed (the
#: closing speed at the first overlap) by PlannerConfig.emergency_min_impact_speed_gain: the
#: normal-bounds plan (an overlapping solution or a fallback above) with the lowest impact speed.
FALLBACK_LOWEST_IMPACT = "lowest_impact"


def _candidates(inst: ProblemInstance, config: PlannerConfig) -> list[tuple[str, np.ndarray | None]]:
    """(name, controls [T, 2] or None) of the normal-bounds fallbacks, in the order they are tried."""
    cfg = config
    candidates = [(FALLBACK_PREVIOUS, inst.warm), (FALLBACK_INITIAL, inst.initial)]
    following = inst.starts.get(START_CAR_FOLLOWING)
    candidates.append((FALLBACK_CAR_FOLLOWING, following.controls if following else car_following_controls(
        inst, nearest_conflict_limit(inst.occupancy, inst.ego_arclength, inst.ego_size[0]), cfg)))
    candidates.append((FALLBACK_BRAKE, braking_in_lane(
        inst.state0, inst.line, polyline_arclength(inst.line), inst.ego_arclength, cfg.horizon_steps, cfg.step_s,
        cfg.wheelbase, cfg.control_lower, cfg.control_upper, max_yaw_acceleration=cfg.max_yaw_acceleration,
        previous_steering=steering_of(inst.previous_control), **_braking_ramp(inst, cfg))))
    return candidates


def _braking_ramp(inst: ProblemInstance, config: PlannerConfig) -> dict:
    """The braking fallback's ramp from the applied acceleration at the jerk bound (none where the
    applied control is unknown or the first acceleration is not bounded)."""
    if inst.previous_control is None or not config.bound_first_acceleration:
        return {}
    return {"start_acceleration": float(inst.previous_control[0]), "max_jerk": config.max_jerk}


def _emergency_or_lowest_impact(inst: ProblemInstance, normal: list, unusable: list[str], config: PlannerConfig
                                ) -> tuple[np.ndarray, str, CheckResult, str, tuple | None]:
    """The emergency stop where it lowers the predicted impact speed enough (or nothing else is
    known), else the plan of `normal` (impact speed, controls, what, check, solution) with the
    lowest impact speed."""
    cfg = config
    controls = braking_in_lane(inst.state0, inst.line, polyline_arclength(inst.line), inst.ego_arclength,
                               cfg.horizon_steps, cfg.step_s, cfg.wheelbase, cfg.control_lower, cfg.control_upper,
                               deceleration=cfg.emergency_deceleration, max_yaw_acceleration=cfg.max_yaw_acceleration,
                               previous_steering=steering_of(inst.previous_control))
    check = safety_check(inst, controls, cfg)
    emergency_impact = impact_speed(inst, controls, check, cfg)
    best = min(normal, key=lambda item: item[0]) if normal else None  # first of equals: cheapest solution
    if best is None or check.passed or emergency_impact < best[0] - cfg.emergency_min_impact_speed_gain:
        impact = "" if best is None else (f"; predicted impact speed {emergency_impact:.2f} m/s, "
                                          f"{best[0]:.2f} within the normal bounds")
        return controls, FALLBACK_EMERGENCY, check, (
            f"{'; '.join(unusable)}: emergency stop at {cfg.emergency_deceleration:g} m/s^2 "
            f"(predicted min clearance {check.min_clearance:.2f} m{impact})"), None
    lowest, controls, what, check, solution = best
    return controls, FALLBACK_LOWEST_IMPACT, check, (
        f"{'; '.join(unusable)}: every plan overlaps and the emergency stop would lower the predicted impact "
        f"speed only to {emergency_impact:.2f} m/s from {lowest:.2f}: driving the {what} "
        f"(predicted min clearance {check.min_clearance:.2f} m)"), solution


def fallback(inst: ProblemInstance, overlapping: list, config: PlannerConfig
             ) -> tuple[np.ndarray, str, CheckResult, str, tuple | None]:
    """No solution passed: the first of previous plan shifted, inverse kinematics, car following,
    braking in lane (normal bounds) that is finite, not reversing and passes the check; else the
    emergency stop, where it lowers the predicted impact speed enough; else the normal-bounds
    plan with the lowest impact speed (`overlapping`: the solutions the check rejected, as
    (start name, result, params, reference, check), as Planner.plan collected them).
    (controls, name, its check, reason, the solution driven or None)."""
    cfg = config
    T = cfg.horizon_steps
    state0 = inst.state0
    candidates = _candidates(inst, cfg)
    unusable = []
    #: (impact speed, controls, what it is, check, solution or None), solutions cheapest first
    normal = [(impact_speed(inst, sol[1].controls.reshape(T, CONTROL_DIM), sol[4], cfg),
               sol[1].controls.reshape(T, CONTROL_DIM), f"{sol[0]} solution", sol[4], sol)
              for sol in sorted(overlapping, key=lambda item: item[1].cost)]
    for name, candidate in candidates:
        if candidate is None:
            continue
        # inside the normal bounds, the first acceleration within the jerk bound of the applied one
        candidate = np.clip(candidate, inst.lower.reshape(T, CONTROL_DIM), inst.upper.reshape(T, CONTROL_DIM))
        states = rollout(state0, candidate, cfg.step_s, cfg.wheelbase)
        if not (np.all(np.isfinite(candidate)) and np.all(np.isfinite(states))
                and np.all(states[:, 3] >= speed_floor(state0, cfg))):
            unusable.append(f"{name} not finite or reversing")
            continue
        check = safety_check(inst, candidate, cfg)
        if check.passed:
            return candidate, name, check, "; ".join(unusable) or f"no solution passed; {name} does", None
        unusable.append(f"{name} overlaps")
        normal.append((impact_speed(inst, candidate, check, cfg), candidate, name, check, None))
    return _emergency_or_lowest_impact(inst, normal, unusable, cfg)
