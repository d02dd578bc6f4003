"""highway-env's junction priority rule, each vehicle predicted once per check instead of once per pair.

At the intersection, `RegulatedRoad.enforce_road_rules` runs five times a second: for every pair
of vehicles it predicts both 3 s ahead at constant speed (`is_conflict_possible`), and where the
two predicted boxes meet, the lower-priority one yields. Each vehicle is predicted again for every
pair it is in, N - 1 times a check; the prediction depends only on the vehicle's state, which the
check does not change (a yielding vehicle gets a target speed of 0, which the constant-speed
prediction does not read).

`enforce_road_rules` here is highway-env's rule with each vehicle's prediction made once per check
and reused for its pairs: the same pairs in the same order, the same distance pre-check and box
test on the same positions and headings, so the same vehicles yield, bit for bit.
"""
from __future__ import annotations

import types

import numpy as np
from highway_env import utils
from highway_env.road.regulation import RegulatedRoad
from highway_env.vehicle.controller import ControlledVehicle, MDPVehicle

#: highway-env's `is_conflict_possible` defaults: predicted every 0.25 s up to (not including) 3 s.
CONFLICT_HORIZON_S = 3
CONFLICT_STEP_S = 0.25


def conflict_possible(v1, v2, prediction_1, prediction_2) -> bool:
    """highway-env's `RegulatedRoad.is_conflict_possible` on predictions made beforehand
    ((positions, headings) of each vehicle's `predict_trajectory_constant_speed`)."""
    for position_1, heading_1, position_2, heading_2 in zip(*prediction_1, *prediction_2, strict=False):
        if np.linalg.norm(position_2 - position_1) > v1.LENGTH:  # highway-env's spherical pre-check
            continue
        if utils.rotated_rectangles_intersect(
            (position_1, 1.5 * v1.LENGTH, 0.9 * v1.WIDTH, heading_1),
            (position_2, 1.5 * v2.LENGTH, 0.9 * v2.WIDTH, heading_2),
        ):
            return True
    return False


def _enforce_road_rules(road) -> None:
    """RegulatedRoad.enforce_road_rules, each vehicle predicted once (module docstring)."""
    for v in road.vehicles:  # unfreeze the vehicles that yielded long enough
        if getattr(v, "is_yielding", False):
            if v.yield_timer >= road.YIELD_DURATION * road.REGULATION_FREQUENCY:
                v.target_speed = v.lane.speed_limit
                delattr(v, "color")
                v.is_yielding = False
            else:
                v.yield_timer += 1
    times = np.arange(CONFLICT_STEP_S, CONFLICT_HORIZON_S, CONFLICT_STEP_S)
    vehicles = road.vehicles
    predictions: dict[int, tuple] = {}

    def predicted(i: int) -> tuple:
        if i not in predictions:
            predictions[i] = vehicles[i].predict_trajectory_constant_speed(times)
        return predictions[i]

    for i in range(len(vehicles) - 1):
        for j in range(i + 1, len(vehicles)):
            if conflict_possible(vehicles[i], vehicles[j], predicted(i), predicted(j)):
                yielding = road.respect_priorities(vehicles[i], vehicles[j])
                if (yielding is not None and isinstance(yielding, ControlledVehicle)
                        and not isinstance(yielding, MDPVehicle)):
                    yielding.color = road.YIELDING_COLOR
                    yielding.target_speed = 0
                    yielding.is_yielding = True
                    yielding.yield_timer = 0


def install_priority_rule(road) -> None:
    """Make a RegulatedRoad instance's enforce_road_rules the once-per-vehicle version (other
    roads, and a RegulatedRoad subclass with a rule of its own, are left alone); a deep copy of
    the road carries it along."""
    cls = type(road)
    if (isinstance(road, RegulatedRoad) and cls.enforce_road_rules is RegulatedRoad.enforce_road_rules
            and cls.is_conflict_possible is RegulatedRoad.is_conflict_possible):  # not a subclass's own rule
        road.enforce_road_rules = types.MethodType(_enforce_road_rules, road)
