"""The ego route's centre line, as the planner's reference line, across junctions and the roundabout.

A route is a sequence of highway-env lanes. It starts at the ego's lane; with a destination
(intersection exit "o1", roundabout exit "nxs") the roads are the network's shortest path
to it, otherwise ("follow the road": highway, merge) each road's single successor road is
taken until the network ends or ROUTE_MAX_LENGTH_M is reached. On each next road the lane
that continues the current one is kept: the lane whose start is nearest to the current
lane's end (the same id among equally near ones), so a merge lane joins the road and a
roundabout entry joins the ring where they really meet.

On multi-lane roads without a destination, `EgoRoute.reference_lines` also offers the
adjacent lanes (id - 1, id + 1) as alternative reference lines, each continued the same way,
so the planner can plan a lane change and keep the cheapest safe plan.

Lines are sampled every POINT_SPACING_M; a `RouteLine.window` around the ego is what the
planner gets (it needs the horizon ahead, not a 10 km motorway).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Hashable

import numpy as np

from motion.polyline import polyline_arclength, project_on_polyline
from sim.scene.lanes import LaneIndex, sample_lane

#: Spacing of route centre-line points [m].
POINT_SPACING_M = 1.0
#: A route without a destination is followed at most this far [m].
ROUTE_MAX_LENGTH_M = 12000.0
#: The planner's reference window: this far behind the ego and ahead of it [m]
#: (3 s at highway-env's 40 m/s top speed is 120 m).
WINDOW_BEHIND_M = 10.0
WINDOW_AHEAD_M = 160.0
#: When tracking the ego along a line, search this far around its previous arc length [m].
TRACK_SEARCH_M = 30.0
#: Lanes starting within this distance of each other count as equally near [m].
CONTINUITY_TOLERANCE_M = 0.05
#: Speed limit used where a lane has none [m/s].
DEFAULT_SPEED_LIMIT_MPS = 20.0


def lane_speed_limit(lane) -> float:
    """A highway-env lane's speed limit [m/s], DEFAULT_SPEED_LIMIT_MPS where it has none."""
    return float(lane.speed_limit if lane.speed_limit is not None else DEFAULT_SPEED_LIMIT_MPS)

@dataclass
class RouteLine:
    """A centre line through consecutive lanes: points [P, 2], arc length [P], speed limit [P]."""

    lanes: tuple[LaneIndex, ...]
    points: np.ndarray  #: [P, 2]
    arclength: np.ndarray  #: [P]
    speed_limit: np.ndarray  #: [P] m/s

    @property
    def length(self) -> float:
        return float(self.arclength[-1])

    def project(self, xy: np.ndarray, near_s: float | None = None) -> tuple[float, float]:
        """(arc length, unsigned lateral distance) of a point; with `near_s`, only the part of the
        line within TRACK_SEARCH_M of it is searched (a route that passes near itself)."""
        s, d = project_on_polyline(xy, self.points, self.arclength, near_s, TRACK_SEARCH_M)
        return float(s[0]), float(d[0])

    def window(self, s: float, behind: float = WINDOW_BEHIND_M, ahead: float = WINDOW_AHEAD_M) -> tuple[np.ndarray, np.ndarray]:
        """(points [p, 2], speed limit [p]) of the line between s - behind and s + ahead (>= 2 points)."""
        lo = max(0, int(np.searchsorted(self.arclength, s - behind)) - 1)
        hi = min(len(self.points), int(np.searchsorted(self.arclength, s + ahead)) + 1)
        hi = max(hi, min(len(self.points), lo + 2))
        lo = min(lo, hi - 2)
        return self.points[lo:hi], self.speed_limit[lo:hi]


def _continuing_lane(network, current: LaneIndex, road: tuple[Hashable, Hashable]) -> LaneIndex:
    """The lane of `road` that continues lane `current`: the one starting nearest to where
    `current` ends (the same id among equally near ones), so the line has no jumps (a
    roundabout entry joins the outer ring, and the outer ring leads to the exit)."""
    lanes = network.graph[road[0]][road[1]]
    here = network.get_lane(current)
    end = here.position(here.length, 0.0)
    gaps = np.array([np.linalg.norm(lane.position(0.0, 0.0) - end) for lane in lanes])
    near = np.flatnonzero(gaps <= gaps.min() + CONTINUITY_TOLERANCE_M)
    best = int(current[2]) if int(current[2]) in near else int(near[0])
    return (road[0], road[1], best)


def route_lanes(network, start: LaneIndex, destination: Hashable | None,
                max_length: float = ROUTE_MAX_LENGTH_M) -> list[LaneIndex]:
    """The lanes of the route from lane `start` to `destination` (None: follow the road)."""
    start = (start[0], start[1], int(start[2]))
    if start[0] not in network.graph or start[1] not in network.graph[start[0]]:
        raise ValueError(f"route start lane {start} is not in the road network")
    lanes = [start]
    if destination is not None:
        if start[1] == destination:
            return lanes
        path = network.shortest_path(start[1], destination)
        if not path:
            raise ValueError(
                f"no road leads from {start[1]!r} to the route destination {destination!r}; "
                "fix Route.destination in scenarios/catalog.py"
            )
        if path[0] != start[1]:
            path = [start[1]] + list(path)
        roads = list(zip(path[:-1], path[1:]))
        for road in roads:
            lanes.append(_continuing_lane(network, lanes[-1], road))
        return lanes
    length = float(network.get_lane(start).length)
    while length < max_length:
        to = lanes[-1][1]
        successors = list(network.graph.get(to, {}))
        if not successors:
            break
        if len(successors) > 1:
            # Keep the road whose continuing lane starts nearest to where we are.
            end = network.get_lane(lanes[-1]).position(network.get_lane(lanes[-1]).length, 0.0)
            cands = [_continuing_lane(network, lanes[-1], (to, nxt)) for nxt in successors]
            nxt = min(cands, key=lambda c: np.linalg.norm(network.get_lane(c).position(0.0, 0.0) - end))
        else:
            nxt = _continuing_lane(network, lanes[-1], (to, successors[0]))
        if nxt in lanes:  # a loop (roundabout ring): stop after one turn
            break
        lanes.append(nxt)
        length += float(network.get_lane(nxt).length)
    return lanes


def route_line(network, lanes: list[LaneIndex], spacing: float = POINT_SPACING_M) -> RouteLine:
    """The centre line through `lanes`, with each lane's speed limit."""
    pts, limits = [], []
    for index in lanes:
        lane = network.get_lane(index)
        p = sample_lane(lane, spacing)
        if pts:
            p = p[1:] if np.linalg.norm(p[0] - pts[-1][-1]) < 1e-6 else p
        pts.append(p)
        limits.append(np.full(len(p), lane_speed_limit(lane)))
    points = np.concatenate(pts)
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])  # drop duplicates where lanes meet
    points = points[keep]
    speed = np.concatenate(limits)[keep]
    return RouteLine(lanes=tuple(lanes), points=points, arclength=polyline_arclength(points), speed_limit=speed)


class EgoRoute:
    """The ego's route in one episode and its reference lines for the planner.

    `route` is fixed at construction (the ego's lane then, and the scenario's destination):
    progress and route completion are measured along it. `reference_lines(lane_index, xy)`
    gives the planner's candidates at a step: the line continuing the ego's current lane,
    then (multi-lane roads, no destination) its left and right neighbours.
    """

    def __init__(self, network, start_lane: LaneIndex, destination: Hashable | None,
                 adjacent_lanes: bool = True) -> None:
        self.network = network
        self.destination = destination
        self.route = route_line(network, route_lanes(network, start_lane, destination))
        self.adjacent_lanes = adjacent_lanes and destination is None
        self._cache: dict[LaneIndex, RouteLine] = {}
        self._track: dict[int, float] = {}  # id(line) -> last arc length of the ego on it
        self._route_s: float | None = None

    def progress(self, xy: np.ndarray) -> float:
        """The ego's arc length along the route, tracked step to step."""
        s, _ = self.route.project(np.asarray(xy, float), self._route_s)
        self._route_s = s
        return s

    def remaining(self, xy: np.ndarray) -> float:
        return self.route.length - self.progress(xy)

    def _line_from(self, lane: LaneIndex) -> RouteLine:
        lane = (lane[0], lane[1], int(lane[2]))
        if lane not in self._cache:
            self._cache[lane] = route_line(self.network, route_lanes(self.network, lane, self.destination))
        return self._cache[lane]

    def reference_lines(self, lane_index: LaneIndex | None) -> list[RouteLine]:
        """Candidate lines: [ego's lane continued, left, right] (only the route on destination routes
        or when the ego's lane is not known / not on the route)."""
        if self.destination is not None or lane_index is None:
            return [self.route]
        lane_index = (lane_index[0], lane_index[1], int(lane_index[2]))
        try:
            lines = [self._line_from(lane_index)]
        except (KeyError, ValueError):
            return [self.route]
        if self.adjacent_lanes:
            n = len(self.network.graph[lane_index[0]][lane_index[1]])
            for side in (lane_index[2] - 1, lane_index[2] + 1):
                if 0 <= side < n:
                    lines.append(self._line_from((lane_index[0], lane_index[1], side)))
        return lines
