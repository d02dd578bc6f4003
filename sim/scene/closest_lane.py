"""highway-env's closest-lane lookup, exact and without measuring every lane.

Every vehicle, on every simulation sub-step, asks its road network for the lane closest to its
position and heading (`RoadNetwork.get_closest_lane_index`): highway-env measures
`lane.distance_with_heading` to every lane of the network and takes the first minimum. On the
roundabout (32 lanes) that is 46 % of a highway-env step, and the oracle policies step a copy
of the scene 30 times per forecast.

`ClosestLaneLookup` returns the same lane index, always: it measures only the lanes that can
be the minimum. For each lane it keeps an axis-aligned box that contains the lane's centre curve
(padded by a sine lane's amplitude); the distance from a position to that box is a lower bound
of highway-env's distance to the lane:
- `distance_with_heading` = |lateral| + the longitudinal excess beyond the lane's ends + a
  non-negative heading term;
- |lateral| + excess >= the Euclidean distance to the centre curve: on a straight lane, the
  L1 distance to the segment; on an arc, |r - R| is the distance to the point Q on the circle
  at the position's angle, and the excess is the arc length from Q to the arc's nearer end,
  which is at least the chord between them;
- a sine lane's lateral is the straight lane's minus amplitude * sin(...).

The lookup measures the lane of the smallest bound first; its distance d0 is at least the
minimum. Every lane whose bound is <= d0 is then measured, in highway-env's order, and the first
minimum among them is returned. A lane left out has bound > d0 >= the minimum, so its distance
is above the minimum, and the first minimum over all lanes is among the measured ones: the
answer is highway-env's, bit for bit (the distances are highway-env's own calls). Lane types
without a box (poly lanes) get a bound of 0 and are always measured. A position or heading that
is not finite, a distance that is not, and a network of few lanes (MIN_LANES_TO_PRUNE) go to
highway-env's own method.
"""
from __future__ import annotations

import math
import types

import numpy as np
from highway_env.road.lane import CircularLane, SineLane, StraightLane

#: Metres taken off every bound, far above the rounding of a distance of a few hundred metres,
#: so that a bound is never above highway-env's computed distance by rounding alone.
BOUND_SLACK_M = 1e-6
#: Networks with fewer lanes keep highway-env's loop: on a 4-lane highway the boxes cost more
#: than the lanes they spare (0.6x), on the 12-lane merge they save 1.6x, on the 32-lane
#: roundabout 3.6x (lookups alone, measured on lane-centred positions of each scene).
MIN_LANES_TO_PRUNE = 8


def lane_box(lane) -> tuple[float, float, float, float] | None:
    """(xmin, ymin, xmax, ymax) of a box holding the lane's centre curve (a sine lane's padded by
    its amplitude), or None for a lane type without one."""
    if isinstance(lane, StraightLane):  # SineLane too: the straight lane it oscillates about
        pad = abs(float(lane.amplitude)) if isinstance(lane, SineLane) else 0.0
        (x0, y0), (x1, y1) = lane.start, lane.end
        return min(x0, x1) - pad, min(y0, y1) - pad, max(x0, x1) + pad, max(y0, y1) + pad
    if isinstance(lane, CircularLane):
        lo, hi = sorted((float(lane.start_phase), float(lane.end_phase)))
        angles = [lo, hi] + [k * math.pi / 2 for k in range(math.ceil(lo / (math.pi / 2)),
                                                            math.floor(hi / (math.pi / 2)) + 1)]
        cx, cy, radius = float(lane.center[0]), float(lane.center[1]), float(lane.radius)
        xs = [cx + radius * math.cos(a) for a in angles]
        ys = [cy + radius * math.sin(a) for a in angles]
        return min(xs), min(ys), max(xs), max(ys)
    return None


class ClosestLaneLookup:
    """The closest-lane lookup of one road network (module docstring); rebuilds its boxes when
    the network's lanes change."""

    def __init__(self, network) -> None:
        self.network = network
        self._lane_count = -1

    def _lanes_now(self) -> int:
        return sum(len(lanes) for to_dict in self.network.graph.values() for lanes in to_dict.values())

    def _build(self) -> None:
        self.indexes, self.lanes, boxes = [], [], []
        for _from, to_dict in self.network.graph.items():
            for _to, lanes in to_dict.items():
                for _id, lane in enumerate(lanes):
                    self.indexes.append((_from, _to, _id))
                    self.lanes.append(lane)
                    box = lane_box(lane)
                    # A lane without a box: a box holding the whole plane, bound 0.
                    boxes.append(box if box is not None else (-np.inf, -np.inf, np.inf, np.inf))
        b = np.asarray(boxes, np.float64).reshape(-1, 4)  # [L lanes, 4]
        self.lower, self.upper = b[:, :2], b[:, 2:]  # [L, 2] each
        self._lane_count = len(self.lanes)

    def lower_bounds(self, position: np.ndarray) -> np.ndarray:
        """[L lanes] lower bounds of every lane's distance_with_heading from `position` [2]."""
        gap = np.maximum(np.maximum(self.lower - position, position - self.upper), 0.0)  # [L, 2]
        return np.hypot(gap[:, 0], gap[:, 1]) - BOUND_SLACK_M

    def closest(self, position: np.ndarray, heading: float | None = None):
        """The index (from, to, id) highway-env's get_closest_lane_index returns."""
        if self._lanes_now() != self._lane_count:
            self._build()
        position = np.asarray(position)
        finite = np.all(np.isfinite(position)) and (heading is None or math.isfinite(heading))
        if self._lane_count < MIN_LANES_TO_PRUNE or not finite:
            return None  # the caller uses highway-env's own method
        bounds = self.lower_bounds(position)
        first = int(np.argmin(bounds))
        d0 = self.lanes[first].distance_with_heading(position, heading)
        if not math.isfinite(d0):
            return None  # a degenerate lane: highway-env's own argmin decides
        candidates = np.flatnonzero(bounds <= d0)  # in highway-env's order; holds `first`
        distances = [d0 if i == first else self.lanes[i].distance_with_heading(position, heading)
                     for i in candidates]
        return self.indexes[int(candidates[int(np.argmin(distances))])]


#: The attribute of a network instance that holds its lookup (deep-copied with the network).
LOOKUP_ATTR = "_closest_lane_lookup"


def _get_closest_lane_index(network, position, heading=None):
    """RoadNetwork.get_closest_lane_index through the network's own lookup."""
    index = getattr(network, LOOKUP_ATTR).closest(position, heading)
    return type(network).get_closest_lane_index(network, position, heading) if index is None else index


def install_closest_lane_lookup(network) -> ClosestLaneLookup:
    """Make this network instance's get_closest_lane_index the exact pruned lookup (the class,
    and every other network, keep highway-env's). A deep copy of the network carries its own
    lookup of the copied lanes. Returns the lookup."""
    lookup = ClosestLaneLookup(network)
    setattr(network, LOOKUP_ATTR, lookup)
    network.get_closest_lane_index = types.MethodType(_get_closest_lane_index, network)
    return lookup
