"""Where PDM-Closed's simulated ego boxes lie on the road (tuplan_garage's PDMScorer ego areas):
per state, whether the box is in several lanes at once, leaves the drivable area, has its centre
off every on-route lane (oncoming traffic), and whether its rear axle lies in an intersection.

The road is the union of the lanes' strips (sim/rules/drivable_area.py: a lane's centre line
widened by half its width) and the junctions' pavement (sim/rules/junctions.py). Each lane is cut
into segments of about `spacing` m; a point's candidate lanes are those of its
`CANDIDATE_SEGMENTS` nearest segment midpoints, and it lies in a lane's strip when its distance
to one of that lane's segments is within half the lane's width plus the tolerance. Following
the published scorer:
- several lanes: more than one lane holds a corner of the box and no lane holds all four;
- off the drivable area: some corner lies in no lane's strip and on no junction's pavement
  (`off_drivable_area`), or the centre lies outside the lane highway-env would assign the box
  (`on_own_lane`: highway-env ends an episode when the ego's centre leaves that lane, even on
  another lane's strip or a junction's pavement);
- oncoming traffic: the centre lies in no on-route lane (a lane of a road the route passes);
- intersection: the rear axle lies in a junction's conflict area (nuPlan's intersection layer:
  the intersection's square, the roundabout's disc).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from motion.angles import wrap_angle
from motion.polyline import project_on_segments_xy
from sim.rules.drivable_area import off_drivable_area, outside_lane_strip
from sim.rules.junctions import junction_areas, outside_polygons

#: highway-env's lane assignment: a radian of heading difference weighs as a metre of distance.
HIGHWAY_ENV_HEADING_WEIGHT = 1.0
#: The centre must stay this far inside the lane highway-env assigns it [m]: the proposals are
#: re-planned each step, and a proposal grazing the lane's edge leaves the ego no way back.
CENTRE_MARGIN_M = 0.25
#: Segments looked at per point (the nearest midpoints; enough for the lanes overlapping a junction).
CANDIDATE_SEGMENTS = 16


@dataclass
class BoxAreas:
    """Per box [...] bool: in several lanes, off the drivable area, centre off the route, rear axle in an intersection."""

    multiple_lanes: np.ndarray
    off_drivable: np.ndarray
    oncoming: np.ndarray
    intersection: np.ndarray


def _outside_polygons_near(points: np.ndarray, polygons: list, reach: float) -> np.ndarray:
    """`outside_polygons` of points [n, 2], each polygon tested only on the points within `reach` of
    its bounding box (the others lie farther than `reach` outside it: inf)."""
    out = np.full(len(points), np.inf)
    for poly in polygons:
        near = np.all((points >= poly.min(0) - reach) & (points <= poly.max(0) + reach), axis=1)
        if near.any():
            out[near] = np.minimum(out[near], outside_polygons(points[near], [poly]))
    return out


class LaneStrips:
    """Every lane of a network as segments with their lane's code, half width and intersection flag."""

    def __init__(self, start: np.ndarray, vec: np.ndarray, lane: np.ndarray, half_width: np.ndarray,
                 keys: list, tolerance: float, conflict_areas: list, pavement: list) -> None:
        """start, vec [S, 2] of each segment; lane [S] its lane's code (into `keys`); half_width [S] [m];
        `tolerance` [m] outside a strip still on it; the junctions' conflict areas and pavement
        (convex polygons [k, 2], sim/rules/junctions.junction_areas)."""
        from scipy.spatial import cKDTree

        self.start, self.vec, self.lane = start, vec, lane
        self.half_width, self.keys, self.tolerance = half_width, keys, tolerance
        self.conflict_areas, self.pavement = conflict_areas, pavement
        self.heading = np.arctan2(vec[:, 1], vec[:, 0])  # [S]
        self._tree = cKDTree(start + 0.5 * vec)

    @classmethod
    def from_lane_map(cls, lane_map: Any, spacing: float, tolerance: float) -> "LaneStrips":
        """The lanes of a sim.scene.lanes.LaneMap, each sampled every `spacing` m."""
        from sim.scene.lanes import sample_lane

        starts, vecs, codes, half, lines, widths = [], [], [], [], [], []
        for code, key in enumerate(lane_map.keys):
            lane = lane_map.lane(key)
            pts = sample_lane(lane, spacing)
            starts.append(pts[:-1])
            vecs.append(np.diff(pts, axis=0))
            codes.append(np.full(len(pts) - 1, code))
            half.append(np.full(len(pts) - 1, 0.5 * float(lane.width_at(0.0))))
            lines.append(pts)
            widths.append(float(lane.width_at(0.0)))
        conflict, pavement = junction_areas(lines, np.array(widths))
        return cls(np.concatenate(starts), np.concatenate(vecs), np.concatenate(codes), np.concatenate(half),
                   list(lane_map.keys), tolerance, conflict, pavement)

    def codes_of_roads(self, lanes: tuple) -> np.ndarray:
        """The codes [n] of every lane of the roads (from, to) that `lanes` (lane indices) pass."""
        roads = {(k[0], k[1]) for k in lanes}
        return np.array([c for c, k in enumerate(self.keys) if (k[0], k[1]) in roads], int)

    def _candidates(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(indices [n, C] of the candidate segments of points xy [n, 2], the points' distances [n, C] to them)."""
        k = min(CANDIDATE_SEGMENTS, len(self.lane))
        _, idx = self._tree.query(xy, k=k)
        idx = idx.reshape(len(xy), k)
        _, distance = project_on_segments_xy(xy[:, :1], xy[:, 1:], self.start[idx, 0], self.start[idx, 1],
                                             self.vec[idx, 0], self.vec[idx, 1])
        return idx, distance

    def holding(self, xy: np.ndarray, candidates: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
        """(lane codes [n, C] of the candidate segments whose strip holds each point of xy [n, 2],
        -1 elsewhere; how far [n] [m] the point lies outside its nearest strip); `candidates`: the
        points' `_candidates` where already found."""
        idx, distance = self._candidates(xy) if candidates is None else candidates
        outside = outside_lane_strip(distance, self.half_width[idx])
        inside = outside <= self.tolerance
        return np.where(inside, self.lane[idx], -1), outside.min(axis=1)

    def on_own_lane(self, xy: np.ndarray, heading: np.ndarray,
                    candidates: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """highway-env's on-road flag [n] of vehicles centred at xy [n, 2] with heading [n]: the centre
        within the strip of the lane highway-env assigns it, the one nearest by distance plus heading
        difference (HIGHWAY_ENV_HEADING_WEIGHT per radian; RoadNetwork.get_closest_lane_index);
        `candidates`: the centres' `_candidates` where already found."""
        idx, distance = self._candidates(xy) if candidates is None else candidates
        cost = distance + HIGHWAY_ENV_HEADING_WEIGHT * np.abs(wrap_angle(heading[:, None] - self.heading[idx]))
        j = np.argmin(cost, axis=1)
        rows = np.arange(len(xy))
        return outside_lane_strip(distance[rows, j], self.half_width[idx[rows, j]]) <= self.tolerance - CENTRE_MARGIN_M

    def box_areas(self, corners: np.ndarray, centre: np.ndarray, heading: np.ndarray, rear_axle: np.ndarray,
                  on_route: np.ndarray) -> BoxAreas:
        """The areas of boxes of corners [..., 4, 2], centres [..., 2], headings [...] and rear axles
        [..., 2], the on-route lane codes [r]."""
        lead = corners.shape[:-2]
        pts = np.concatenate([corners.reshape(-1, 4, 2), centre.reshape(-1, 1, 2), rear_axle.reshape(-1, 1, 2)], 1)
        n = len(pts)
        # The corners and centres' candidate segments, found once (the rear axles need none).
        idx, distance = self._candidates(pts[:, :5].reshape(-1, 2))
        codes, outside = self.holding(pts[:, :5].reshape(-1, 2), (idx, distance))
        codes = codes.reshape(n, 5, -1)
        outside = outside.reshape(n, 5)
        centres = (idx.reshape(n, 5, -1)[:, 4], distance.reshape(n, 5, -1)[:, 4])
        corner_codes = codes[:, :4].reshape(n, -1)  # [n, 4 C]
        ordered = np.sort(corner_codes, axis=1)
        distinct = ((np.diff(ordered, axis=1) != 0) & (ordered[:, 1:] >= 0)).sum(1) + (ordered[:, 0] >= 0)
        # A lane holds all four corners: one of corner 0's lanes is among each other corner's.
        first = codes[:, 0]  # [n, C]
        in_all = np.ones(first.shape, bool)
        for c in range(1, 4):
            in_all &= (first[:, :, None] == codes[:, c][:, None, :]).any(-1)
        single = (in_all & (first >= 0)).any(1)
        centre_codes = codes[:, 4]
        on = np.isin(centre_codes, on_route) & (centre_codes >= 0)
        corner_out = outside[:, :4].copy()
        off_strips = corner_out > self.tolerance
        if off_strips.any():  # on no strip: maybe on a junction's pavement
            corner_out[off_strips] = np.minimum(corner_out[off_strips],
                                                _outside_polygons_near(pts[:, :4][off_strips], self.pavement,
                                                                       self.tolerance))
        junction = _outside_polygons_near(pts[:, 5], self.conflict_areas, 0.0) <= 0.0
        # highway-env ends an episode once the ego's centre leaves the lane it assigns: off the road too.
        off = off_drivable_area(corner_out, self.tolerance) | ~self.on_own_lane(pts[:, 4], heading.reshape(-1), centres)
        return BoxAreas(multiple_lanes=((distinct > 1) & ~single).reshape(lead), off_drivable=off.reshape(lead),
                        oncoming=(~on.any(1)).reshape(lead), intersection=junction.reshape(lead))
