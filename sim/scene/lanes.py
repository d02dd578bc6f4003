"""Lane centre lines of a highway-env road network as fixed-length segments, once per episode.

`LaneMap(road.network)` samples every lane of `network.lanes_dict()` into segments of about
`SEGMENT_LENGTH_M` (each lane is cut into `ceil(length / SEGMENT_LENGTH_M)` equal pieces, so
segments end exactly at the lane ends), with the attributes of `predictor/sample.py`
`LANE_ATTRS`:

* `is_intersection`: the lane leaves a node that branches to more than one road (the
  intersection's `ir*` -> `il*` connectors, the roundabout's exits), or it turns and touches a
  branching or merging node (the whole roundabout ring);
* `turn_direction`: from the heading change along the lane, TURN_RIGHT when it exceeds
  +TURN_THRESHOLD_RAD (highway-env's y axis points down, so a right turn is +pi/2),
  TURN_LEFT below -TURN_THRESHOLD_RAD, TURN_NONE otherwise;
* `forbidden`, `speed_limit` [m/s], `priority` (clipped to 0..3): the lane's own fields, the
  speed limit as `assign_speed_limits` leaves it.

Speed limits (`assign_speed_limits`, applied by sim/scene/env.py to every road it builds, before
any vehicle is placed, so background traffic, every policy, the speed-limit metric and the
predictor's lane input read the same value):

* a straight lane keeps the limit highway-env gives it (`speed_limit=30` m/s on the motorway and
  the merge, 10 m/s on the intersection's approaches), except where highway-env leaves its
  constructor's 20 m/s default in an urban scene: the roundabout's approaches and exits get
  URBAN_SPEED_LIMIT_MPS, the usual 50 km/h limit inside built-up areas;
* a lane that curves tighter than CURVE_RULE_MAX_RADIUS_M gets at most the speed the
  road-design speed-radius relation allows on its tightest radius (`curve_speed_limit`: FHWA's
  roundabout guide as kept in NCHRP Report 672, "Roundabouts: An Informational Guide", 2nd ed.,
  2010, for a cross slope of +0.02: V = 3.4415 R^0.3861, V in mph, R in ft): the roundabout's
  20 and 24 m ring lanes 7.74 and 8.30 m/s, its entries and exits (tightest radius 20.6 m)
  7.83 m/s, the intersection's 9 m right turns 5.69 m/s and 13 m left turns 6.55 m/s (lateral
  accelerations 2.9-3.6 m/s^2). Wider curves (the merge's on-ramp bends at about 200 m) keep
  their lane's limit: the relation is one for low-speed urban curves.

Each segment keeps its lane (`seg_lane`, a code into `LaneMap.keys`), so closed-loop code can
go from a segment back to the highway-env lane object (`LaneMap.lane(index)`), which has the
exact `position`, `heading_at`, `local_coordinates` the route polylines are built on.

`LaneMap.crop(points, radius)` returns the segments whose midpoint lies within `radius` of any
point: midpoints are sorted by x once, each point is compared with its own x-window only, so a
10 km highway map (20,000 segments) crops in well under a millisecond.
"""
from __future__ import annotations

import math
from typing import Hashable

import numpy as np

from predictor.sample import LANE_ATTR_DIM, LANE_ATTRS, TURN_LEFT, TURN_NONE, TURN_RIGHT
from motion.angles import wrap_angle

#: Target length of a lane segment [m]. Chord error on highway-env's tightest curve (the
#: intersection's 9 m right turn) is s^2 / (8 r) = 0.056 m at 2 m; see README "Lane segments".
SEGMENT_LENGTH_M = 2.0
#: |heading change| along a lane above which it is a turn [rad] (30 degrees).
TURN_THRESHOLD_RAD = math.pi / 6
#: Priority values are clipped to 0..MAX_PRIORITY (predictor/sample.py cardinality 4).
MAX_PRIORITY = 3
#: The speed limit inside built-up areas (50 km/h) [m/s]: lanes of an urban scene that highway-env
#: leaves at its constructor default.
URBAN_SPEED_LIMIT_MPS = 50.0 / 3.6
#: The speed limit highway-env's lane constructors give a lane its scene sets none for [m/s].
HIGHWAY_ENV_DEFAULT_SPEED_LIMIT_MPS = 20.0
#: The speed-radius relation of low-speed curves, V = CURVE_SPEED_COEFFICIENT_MPH x R^CURVE_SPEED_EXPONENT
#: (V in mph, R in ft; NCHRP Report 672, cross slope +0.02; see the module docstring).
CURVE_SPEED_COEFFICIENT_MPH = 3.4415
CURVE_SPEED_EXPONENT = 0.3861
_FT_PER_M = 1.0 / 0.3048
_MPS_PER_MPH = 0.44704
#: Curves tighter than this radius get the curve speed as their limit [m]; wider ones keep theirs.
CURVE_RULE_MAX_RADIUS_M = 100.0
#: Spacing of the heading samples a lane's tightest radius is measured from [m].
CURVATURE_SPACING_M = 0.5

_COL = {name: i for i, name in enumerate(LANE_ATTRS)}

#: A highway-env lane index: (from node, to node, lane id).
LaneIndex = tuple[Hashable, Hashable, int]


def sample_lane(lane, spacing: float = SEGMENT_LENGTH_M) -> np.ndarray:
    """[n + 1, 2] points of the lane centre line at equal spacing <= `spacing` [m], ends included."""
    length = float(lane.length)
    n = max(1, int(math.ceil(length / spacing - 1e-9)))
    s = np.linspace(0.0, length, n + 1)
    if type(lane).__name__ == "StraightLane":  # exact and vectorised; subclasses (SineLane) bend
        return np.asarray(lane.start, float)[None, :] + s[:, None] * np.asarray(lane.direction, float)[None, :]
    return np.array([lane.position(float(si), 0.0) for si in s], dtype=float)


def lane_turn_direction(lane, threshold: float = TURN_THRESHOLD_RAD) -> int:
    """TURN_LEFT / TURN_RIGHT / TURN_NONE from the heading change along the lane (y axis down:
    a right turn has a positive change)."""
    length = float(lane.length)
    s = np.linspace(0.0, length, 9)
    headings = np.array([lane.heading_at(float(x)) for x in s])
    change = float(np.sum(wrap_angle(np.diff(headings))))
    if change > threshold:
        return TURN_RIGHT
    if change < -threshold:
        return TURN_LEFT
    return TURN_NONE


def curve_speed_limit(radius_m: float) -> float:
    """The road-design speed [m/s] of a low-speed curve of radius `radius_m` [m] (NCHRP Report 672's
    speed-radius relation, cross slope +0.02): 7.74 m/s at 20 m, 5.69 m/s at 9 m."""
    if not radius_m > 0.0:
        raise ValueError(f"curve_speed_limit: radius_m={radius_m!r} must be > 0 [m]")
    return float(CURVE_SPEED_COEFFICIENT_MPH * (radius_m * _FT_PER_M) ** CURVE_SPEED_EXPONENT * _MPS_PER_MPH)


def lane_min_radius(lane, spacing: float = CURVATURE_SPACING_M) -> float:
    """The tightest radius of curvature along a lane [m] (inf for a straight one): a CircularLane's
    radius, else from the heading change between samples `spacing` m apart."""
    kind = type(lane).__name__
    if kind == "StraightLane":
        return math.inf
    if kind == "CircularLane":
        return float(lane.radius)
    length = float(lane.length)
    n = max(2, int(math.ceil(length / spacing)) + 1)
    s = np.linspace(0.0, length, n)
    headings = np.array([lane.heading_at(float(x)) for x in s])
    curvature = np.abs(wrap_angle(np.diff(headings))) / np.diff(s)
    peak = float(curvature.max(initial=0.0))
    return math.inf if peak <= 0.0 else 1.0 / peak


def realistic_speed_limit(lane, urban: bool) -> float:
    """A lane's speed limit [m/s] by the module docstring's rule: its own (URBAN_SPEED_LIMIT_MPS where
    an `urban` scene leaves highway-env's constructor default), capped on tight curves."""
    own = lane.speed_limit
    if own is None or (urban and float(own) == HIGHWAY_ENV_DEFAULT_SPEED_LIMIT_MPS):
        own = URBAN_SPEED_LIMIT_MPS
    limit = float(own)
    radius = lane_min_radius(lane)
    if radius < CURVE_RULE_MAX_RADIUS_M:
        limit = min(limit, curve_speed_limit(radius))
    return limit


def assign_speed_limits(network, urban: bool) -> None:
    """Set every lane's `speed_limit` of a highway-env road network to `realistic_speed_limit`
    (in place; `urban`: the scene is a built-up one, the roundabout)."""
    for lane in network.lanes_list():
        lane.speed_limit = realistic_speed_limit(lane, urban)


class LaneMap:
    """All lanes of a road network, sampled into segments (see the module docstring).

    Attributes (L segments, float32 unless said):
      keys: list of lane indices (from, to, id) in `lanes_dict()` order; `code[key]` -> int
      seg_start [L, 2], seg_vec [L, 2], seg_attr [L, LANE_ATTR_DIM]
      seg_lane [L] int32: lane code of each segment; seg_s [L] float64: its start along the lane
      lane_attr [num_lanes, LANE_ATTR_DIM]: the attributes per lane code
      lane_group [num_lanes] int32: one code per (from, to) road, for lane-change detection
    """

    def __init__(self, network, segment_length: float = SEGMENT_LENGTH_M) -> None:
        self.network = network
        self.segment_length = float(segment_length)
        lanes = network.lanes_dict()
        self.keys: list[LaneIndex] = list(lanes.keys())
        self.code: dict[LaneIndex, int] = {k: i for i, k in enumerate(self.keys)}
        self._lanes = [lanes[k] for k in self.keys]
        groups: dict[tuple, int] = {}
        self.lane_group = np.array([groups.setdefault((k[0], k[1]), len(groups)) for k in self.keys], np.int32)

        branching = {node for node, targets in network.graph.items() if len(targets) > 1}
        incoming: dict = {}
        for node, targets in network.graph.items():
            for target in targets:
                incoming.setdefault(target, set()).add(node)
        junction = branching | {node for node, sources in incoming.items() if len(sources) > 1}
        attr = np.zeros((len(self.keys), LANE_ATTR_DIM), np.float32)
        starts, vecs, seg_lane, seg_s = [], [], [], []
        for code, (key, lane) in enumerate(zip(self.keys, self._lanes)):
            turn = lane_turn_direction(lane)
            in_junction = key[0] in branching or (turn != TURN_NONE and (key[0] in junction or key[1] in junction))
            attr[code, _COL["is_intersection"]] = float(in_junction)
            attr[code, _COL["turn_direction"]] = float(turn)
            attr[code, _COL["forbidden"]] = float(bool(lane.forbidden))
            speed_limit = lane.speed_limit if lane.speed_limit is not None else 0.0
            attr[code, _COL["speed_limit"]] = float(speed_limit)
            attr[code, _COL["priority"]] = float(min(max(int(lane.priority), 0), MAX_PRIORITY))
            pts = sample_lane(lane, self.segment_length)
            starts.append(pts[:-1])
            vecs.append(np.diff(pts, axis=0))
            seg_lane.append(np.full(len(pts) - 1, code, np.int32))
            seg_s.append(np.linspace(0.0, float(lane.length), len(pts))[:-1])
        self.lane_attr = attr
        self.seg_start = np.concatenate(starts).astype(np.float32) if starts else np.zeros((0, 2), np.float32)
        self.seg_vec = np.concatenate(vecs).astype(np.float32) if vecs else np.zeros((0, 2), np.float32)
        self.seg_lane = np.concatenate(seg_lane) if seg_lane else np.zeros(0, np.int32)
        self.seg_s = np.concatenate(seg_s) if seg_s else np.zeros(0)
        self.seg_attr = attr[self.seg_lane] if len(self.seg_lane) else np.zeros((0, LANE_ATTR_DIM), np.float32)
        # Crop index: midpoints sorted by x.
        mid = self.seg_start.astype(np.float64) + 0.5 * self.seg_vec.astype(np.float64)
        self._order = np.argsort(mid[:, 0], kind="stable")
        self._mid_sorted = mid[self._order]

    # -- lookups
    def __len__(self) -> int:
        return int(self.seg_start.shape[0])

    @property
    def num_lanes(self) -> int:
        return len(self.keys)

    def lane(self, index: LaneIndex | int):
        """The highway-env lane object (StraightLane / CircularLane / SineLane) for a lane index
        `(from, to, id)` or a lane code."""
        if isinstance(index, (int, np.integer)):
            return self._lanes[int(index)]
        return self._lanes[self.code[tuple(index)]]

    def attributes(self, index: LaneIndex | int) -> dict[str, float]:
        """The LANE_ATTRS of one lane as a dict."""
        code = int(index) if isinstance(index, (int, np.integer)) else self.code[tuple(index)]
        return {name: float(self.lane_attr[code, i]) for i, name in enumerate(LANE_ATTRS)}

    # -- crop
    def crop(self, points: np.ndarray, radius: float) -> np.ndarray:
        """Indices (ascending) of segments whose midpoint is within `radius` of any of `points` [P, 2]."""
        pts = np.asarray(points, np.float64).reshape(-1, 2)
        if pts.shape[0] == 0 or len(self) == 0:
            return np.zeros(0, np.int64)
        xs = self._mid_sorted[:, 0]
        los = np.searchsorted(xs, pts[:, 0] - radius, side="left")
        his = np.searchsorted(xs, pts[:, 0] + radius, side="right")
        r2 = radius * radius
        hits = []
        for p, lo, hi in zip(pts, los, his):  # each point against its own x-window only
            if hi <= lo:
                continue
            d = self._mid_sorted[lo:hi] - p
            hits.append(lo + np.flatnonzero((d * d).sum(-1) <= r2))
        if not hits:
            return np.zeros(0, np.int64)
        return np.sort(self._order[np.unique(np.concatenate(hits))])

    def segments(self, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(start [K, 2], vec [K, 2], attr [K, A]) float32 for segment indices."""
        return self.seg_start[indices], self.seg_vec[indices], self.seg_attr[indices]
