"""Where the ego is on the road, step by step, from the lane geometry in its log alone.

The log holds every lane the ego can reach (centre line sampled every 2 m, width, speed
limit; sim/loop/episode_log.py). From it, per step of the ego's box:
- its lane: among the lanes whose strip holds the ego's centre, the one best aligned with the
  ego's heading (within ALIGNED_MAX_ANGLE), nearest to its centre line on a tie;
- straddling: nuPlan's "in multiple lanes or non-drivable area" (`classify_at_fault_collisions`
  with the lane-change metric's `get_common_or_connected_route_objs_of_corners`), the negation of
  `in_common_or_connected_lanes`: each of the box's four corners lies in some lane strip, and
  either one lane holds all four, or the rear corners lie in one lane or a lane and its successor
  and each front corner lies in (or in a predecessor of) the lane or successor of the opposite
  rear corner. No tolerance: a corner just over a lane's edge is in the next lane (or off the
  lanes). nuPlan looks a corner up among the previous step's lanes first; every strip holding it
  counts here (the same where lanes do not overlap);
- off the drivable area (nuPlan's drivable-area compliance, sim/rules/drivable_area.py): a corner
  farther than EVALUATION_TOLERANCE_M outside every lane strip and every junction's pavement
  (sim/rules/junctions.py), or highway-env's own `on_road` flag down (logged per step; the caller
  combines them);
- in a junction: its rear axle inside a junction's conflict area (nuPlan's intersection layer,
  sim/rules/junctions.py), for TTC's lateral agents and the collisions of an ego stopped there;
- driven against the lane direction (sim/rules/driving_direction.py): the centre's step
  displacement along the best-aligned lane holding it, counted when negative;
- its lane's speed limit (NaN when the log predates speed limits or no lane holds it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.angles import wrap_angle
from motion.boxes import box_corners
from motion.polyline import MIN_SEGMENT_LENGTH2_M2, project_on_segments
from sim.rules.collisions import HIGHWAY_ENV_REAR_AXLE_FRACTION, rear_axle_xy
from sim.rules.drivable_area import EVALUATION_TOLERANCE_M, off_drivable_area, outside_lane_strip
from sim.rules.driving_direction import against_direction_m
from sim.rules.junctions import in_common_or_connected_lanes, junction_areas, outgoing_lanes, outside_polygons

#: A lane counts as the ego's only if its direction is within this of the ego's heading [rad].
ALIGNED_MAX_ANGLE = np.pi / 4.0
#: Points per chunk of the point-to-segment distance computation (bounds memory).
_CHUNK = 256


@dataclass(frozen=True)
class RoadOccupancy:
    """Per step of the ego (S steps; NaN / False where the ego is absent)."""

    lane: np.ndarray  #: [S] int, index of the ego's lane (-1: none holds its centre)
    straddling: np.ndarray  #: [S] bool: not within one lane or connected lanes (nuPlan)
    off_drivable: np.ndarray  #: [S] bool
    in_junction: np.ndarray  #: [S] bool: the rear axle inside a junction's conflict area
    against_direction_m: np.ndarray  #: [S] distance driven against the lane direction from s to s + 1 [m]
    speed_limit: np.ndarray  #: [S] the ego's lane's speed limit [m/s]; NaN if unknown


@dataclass(frozen=True)
class _Segments:
    start: np.ndarray  # [M, 2]
    vec: np.ndarray  # [M, 2]
    lane: np.ndarray  # [M] lane index
    first: np.ndarray  # [L] index of each lane's first segment (lanes with >= 1 segment)
    lanes: np.ndarray  # [L'] lane index of each group in `first`


def _segments(lanes: list[np.ndarray], lo: np.ndarray, hi: np.ndarray) -> _Segments:
    """The lanes' segments with an end inside the box lo..hi [2] (the rest cannot be nearest)."""
    starts, vecs, ids = [], [], []
    for i, line in enumerate(lanes):
        line = np.asarray(line, np.float64)
        if len(line) < 2:
            continue
        inside = np.all((line >= lo) & (line <= hi), axis=1)
        keep = inside[:-1] | inside[1:]
        if not keep.any():
            continue
        starts.append(line[:-1][keep])
        vecs.append(np.diff(line, axis=0)[keep])
        ids.append(np.full(int(keep.sum()), i))
    if not starts:
        z = np.zeros((0, 2))
        return _Segments(z, z, np.zeros(0, int), np.zeros(0, int), np.zeros(0, int))
    lane = np.concatenate(ids)
    first = np.concatenate([[0], np.flatnonzero(np.diff(lane)) + 1])
    return _Segments(np.concatenate(starts), np.concatenate(vecs), lane, first, lane[first])


def _lane_distances(points: np.ndarray, seg: _Segments, num_lanes: int,
                    with_tangent: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(distance [n, L] of each point to each lane's centre line, unit tangent [n, L, 2] there
    if `with_tangent`, else zeros). Lanes without (nearby) geometry get distance inf."""
    n = len(points)
    dist = np.full((n, num_lanes), np.inf)
    tangent = np.zeros((n, num_lanes, 2))
    if len(seg.start) == 0:
        return dist, tangent
    unit = seg.vec / np.sqrt(np.maximum(np.sum(seg.vec**2, axis=1), MIN_SEGMENT_LENGTH2_M2))[:, None]  # [M, 2]
    for lo in range(0, n, _CHUNK):
        p = points[lo:lo + _CHUNK]  # [c, 2]
        _, d = project_on_segments(p[:, None, :], seg.start[None], seg.vec[None])  # [c, M]
        best = np.minimum.reduceat(d, seg.first, axis=1)  # [c, L']
        dist[lo:lo + len(p), seg.lanes] = best
        if not with_tangent:
            continue
        # Tangent of each lane's nearest segment.
        for g, lane in enumerate(seg.lanes):
            end = seg.first[g + 1] if g + 1 < len(seg.first) else len(seg.start)
            k = seg.first[g] + np.argmin(d[:, seg.first[g]:end], axis=1)
            tangent[lo:lo + len(p), lane] = unit[k]
    return dist, tangent


def _ego_lane(centre_d: np.ndarray, centre_t: np.ndarray, psi: np.ndarray, half: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """(lane index [n], -1 where none, and which lanes hold the centre [n, L]) from the centre's
    distances [n, L] and lane tangents [n, L, 2] there, the heading [n] and half widths [L]."""
    holds = centre_d <= half[None, :]
    lane_psi = np.arctan2(centre_t[..., 1], centre_t[..., 0])
    aligned = holds & (np.abs(wrap_angle(psi[:, None] - lane_psi)) <= ALIGNED_MAX_ANGLE)
    rank = np.where(aligned, centre_d, np.inf)
    best = np.argmin(rank, axis=1)
    has_lane = np.isfinite(rank[np.arange(len(best)), best])
    return np.where(has_lane, best, -1), holds


def road_occupancy(lanes: list[np.ndarray], widths: np.ndarray, speed_limits: np.ndarray, state: np.ndarray,
                   length: float, width: float) -> RoadOccupancy:
    """RoadOccupancy of a box of `length` x `width` along `state` [S, 4] (x, y, psi, v; NaN rows absent)."""
    state = np.asarray(state, np.float64)
    widths = np.asarray(widths, np.float64)
    limits = np.asarray(speed_limits, np.float64)
    s, num_lanes = len(state), len(lanes)
    present = np.isfinite(state).all(axis=1)
    out_lane = np.full(s, -1)
    straddling, off, in_junction = np.zeros(s, bool), np.zeros(s, bool), np.zeros(s, bool)
    against = np.zeros(s)
    speed_limit = np.full(s, np.nan)
    idx = np.flatnonzero(present)
    if idx.size == 0 or num_lanes == 0:
        return RoadOccupancy(out_lane, straddling, off, in_junction, against, speed_limit)  # no geometry: nothing known
    st = state[idx]
    # Only segments near the ego's path can be nearest to its box (margin: the widest lane + a box).
    margin = float(widths.max(initial=0.0)) + length + width
    seg = _segments(lanes, st[:, :2].min(axis=0) - margin, st[:, :2].max(axis=0) + margin)
    corners = box_corners(st[:, :2], st[:, 2], length, width)  # [n, 4, 2]
    corner_d, _ = _lane_distances(corners.reshape(-1, 2), seg, num_lanes)
    corner_out = outside_lane_strip(corner_d.reshape(len(idx), 4, num_lanes), widths[None, None, :] / 2.0)  # [n, 4, L]
    conflict, pavement = junction_areas(lanes, widths)
    # Off the drivable area: a corner beyond every lane strip and junction pavement by more than the tolerance.
    off[idx] = off_drivable_area(np.minimum(corner_out.min(axis=2), outside_polygons(corners, pavement)),
                                 EVALUATION_TOLERANCE_M)
    straddling[idx] = ~in_common_or_connected_lanes(corner_out <= 0.0, outgoing_lanes(lanes))
    axle = rear_axle_xy(st[:, :2], st[:, 2], HIGHWAY_ENV_REAR_AXLE_FRACTION * length)
    in_junction[idx] = outside_polygons(axle, conflict) <= 0.0
    centre_d, centre_t = _lane_distances(st[:, :2], seg, num_lanes, with_tangent=True)  # [n, L], [n, L, 2]
    lane, holds = _ego_lane(centre_d, centre_t, st[:, 2], widths / 2.0)
    out_lane[idx] = lane
    speed_limit[idx] = np.where(lane >= 0, limits[lane] if len(limits) == num_lanes else np.nan, np.nan)
    # Against the lane direction: step displacement along the best-aligned lane holding the centre.
    step_xy = np.diff(state[:, :2], axis=0)  # [S - 1, 2]
    for r, i in enumerate(idx):
        if i + 1 >= s or not present[i + 1] or not holds[r].any():
            continue
        against[i] = against_direction_m(step_xy[i], centre_t[r][holds[r]])  # the lanes holding the centre
    return RoadOccupancy(out_lane, straddling, off, in_junction, against, speed_limit)
