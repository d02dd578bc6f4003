"""highway-env's leader / follower search, exact and without projecting every vehicle.

IDM and MOBIL ask the road for the vehicles ahead of and behind a vehicle on a lane
(`Road.neighbour_vehicles`) several times per vehicle and step: highway-env projects every
vehicle and object of the road onto that lane and keeps those `on_lane` with a 1 m margin. On
the roundabout that is a third of a highway-env step.

A position is on a lane only if its lateral coordinate is within half the lane's width plus the
margin and its longitudinal one within VEHICLE_LENGTH of the lane's ends, so it lies within
width / 2 + margin + VEHICLE_LENGTH of the lane's centre curve (a sine lane's: of its straight
axis plus the amplitude): inside the lane's box (`closest_lane.lane_box`) grown by that much.
`neighbour_vehicles` here projects only the vehicles inside that grown box, in highway-env's
order and with highway-env's own projection and tests, so it returns highway-env's pair, bit
for bit. On a road that also searches the connected lane segments
(`neighbour_vehicles_connected_lanes`, the v1 scenes), a vehicle is projected when it lies in
any searched lane's box, and matched on the first lane it is on, as highway-env does. A lane
type without a box goes to highway-env's own method.
"""
from __future__ import annotations

import types

import numpy as np
from highway_env.vehicle.objects import Landmark

from sim.scene.closest_lane import BOUND_SLACK_M, lane_box

#: highway-env's neighbour search counts a vehicle on a lane within this margin of its width [m].
ON_LANE_MARGIN_M = 1.0
#: The attribute a lane caches its grown box under (deep-copied with the lane).
REACH_BOX_ATTR = "_neighbour_reach_box"


def reach_box(lane) -> np.ndarray | None:
    """[4] (xmin, ymin, xmax, ymax) holding every position highway-env counts on `lane` in its
    neighbour search, or None for a lane type without a box; cached on the lane."""
    box = getattr(lane, REACH_BOX_ATTR, False)
    if box is False:
        box = lane_box(lane)
        if box is not None:
            grow = float(lane.width) / 2 + ON_LANE_MARGIN_M + float(lane.VEHICLE_LENGTH) + BOUND_SLACK_M
            box = np.asarray(box, np.float64) + np.array([-grow, -grow, grow, grow])
        setattr(lane, REACH_BOX_ATTR, box)
    return box


def search_lanes(road, lane_index, lane) -> list[tuple[object, float]]:
    """[(lane, offset of its longitudinal coordinate into `lane`'s)]: `lane` itself and, on a road
    that searches connected lanes (`neighbour_vehicles_connected_lanes`), the next and previous
    lane segments, in highway-env's order."""
    lanes_offsets: list[tuple[object, float]] = [(lane, 0)]
    if road.neighbour_vehicles_connected_lanes:
        _from, _to, _id = lane_index
        for next_lanes in road.network.graph.get(_to, {}).values():
            if _id < len(next_lanes):
                lanes_offsets.append((next_lanes[_id], lane.length))
            elif next_lanes:
                lanes_offsets.append((next_lanes[0], lane.length))
        for to_dict in road.network.graph.values():
            if _from in to_dict:
                prev_lanes = to_dict[_from]
                if _id < len(prev_lanes):
                    prev_lane = prev_lanes[_id]
                elif prev_lanes:
                    prev_lane = prev_lanes[0]
                else:
                    continue
                lanes_offsets.append((prev_lane, -prev_lane.length))
    return lanes_offsets


def _neighbour_vehicles(road, vehicle, lane_index=None):
    """Road.neighbour_vehicles, projecting only the vehicles that can be on a searched lane."""
    lane_index = lane_index or vehicle.lane_index
    if not lane_index:
        return None, None
    lane = road.network.get_lane(lane_index)
    lanes_offsets = search_lanes(road, lane_index, lane)
    boxes = [reach_box(search_lane) for search_lane, _ in lanes_offsets]
    if any(box is None for box in boxes):
        return type(road).neighbour_vehicles(road, vehicle, lane_index)
    b = np.asarray(boxes)  # [S searched lanes, 4]
    others = road.vehicles + road.objects
    positions = np.array([v.position for v in others], np.float64).reshape(-1, 1, 2)  # [N, 1, 2]
    inside = np.all((positions >= b[None, :, :2]) & (positions <= b[None, :, 2:]), axis=2)  # [N, S]
    s = lane.local_coordinates(vehicle.position)[0]
    s_front = s_rear = None
    v_front = v_rear = None
    for i in np.flatnonzero(inside.any(axis=1)):  # highway-env's loop, over the vehicles near a searched lane
        v = others[i]
        if v is vehicle or isinstance(v, Landmark):
            continue
        for search_lane, offset in lanes_offsets:
            s_v, lat_v = search_lane.local_coordinates(v.position)
            if not search_lane.on_lane(v.position, s_v, lat_v, margin=ON_LANE_MARGIN_M):
                continue
            s_v += offset
            if s <= s_v and (s_front is None or s_v <= s_front):
                s_front, v_front = s_v, v
            if s_v < s and (s_rear is None or s_v > s_rear):
                s_rear, v_rear = s_v, v
            break  # matched on this lane, as highway-env stops there
    return v_front, v_rear


def install_neighbour_search(road) -> None:
    """Make this road instance's neighbour_vehicles the pruned search (module docstring); a deep
    copy of the road (the oracle's fork) carries it along."""
    road.neighbour_vehicles = types.MethodType(_neighbour_vehicles, road)
