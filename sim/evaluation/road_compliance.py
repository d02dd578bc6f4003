"""Where the ego is on the road, step by step, from the lane geometry in its log alone.

The log holds every lane the ego can reach (centre line sampled every 2 m, width, speed
limit; sim/loop/episode_log.py). From it, per step of the ego's box:
- its lane: among the lanes whose strip holds the ego's centre, the one best aligned with the
  ego's heading (within ALIGNED_MAX_ANGLE), nearest to its centre line on a tie;
- straddling (nuPlan's "in several lanes at once", e.g. changing lanes): the box reaches out
  of its lane's strip sideways by more than STRADDLE_TOLERANCE_M, or no lane holding the
  centre is aligned with the ego (it crosses lanes). The lateral extent of a box of length l
  and width w at heading difference d to the lane is l/2 |sin d| + w/2 |cos d|. Measured
  sideways only, so passing from one lane into its successor is not straddling;
- off the drivable area (nuPlan's drivable-area compliance, sim/rules/drivable_area.py): a corner
  farther than EVALUATION_TOLERANCE_M outside every lane strip, or highway-env's own `on_road`
  flag down (logged per step; the caller combines them);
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
from sim.rules.drivable_area import EVALUATION_TOLERANCE_M, off_drivable_area, outside_lane_strip
from sim.rules.driving_direction import against_direction_m

#: A lane counts as the ego's only if its direction is within this of the ego's heading [rad].
ALIGNED_MAX_ANGLE = np.pi / 4.0
#: Sideways reach beyond the lane strip tolerated before the ego counts as straddling [m].
STRADDLE_TOLERANCE_M = 0.1
#: Points per chunk of the point-to-segment distance computation (bounds memory).
_CHUNK = 256


@dataclass(frozen=True)
class RoadOccupancy:
    """Per step of the ego (S steps; NaN / False where the ego is absent)."""

    lane: np.ndarray  #: [S] int, index of the ego's lane (-1: none holds its centre)
    straddling: np.ndarray  #: [S] bool
    off_drivable: np.ndarray  #: [S] bool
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


def road_occupancy(lanes: list[np.ndarray], widths: np.ndarray, speed_limits: np.ndarray, state: np.ndarray,
                   length: float, width: float) -> RoadOccupancy:
    """RoadOccupancy of a box of `length` x `width` along `state` [S, 4] (x, y, psi, v; NaN rows absent)."""
    state = np.asarray(state, np.float64)
    widths = np.asarray(widths, np.float64)
    limits = np.asarray(speed_limits, np.float64)
    s, num_lanes = len(state), len(lanes)
    present = np.isfinite(state).all(axis=1)
    out_lane = np.full(s, -1)
    straddling = np.zeros(s, bool)
    off = np.zeros(s, bool)
    against = np.zeros(s)
    speed_limit = np.full(s, np.nan)
    idx = np.flatnonzero(present)
    if idx.size == 0 or num_lanes == 0:
        return RoadOccupancy(out_lane, straddling, off, against, speed_limit)  # no geometry: nothing known
    st = state[idx]
    # Only segments near the ego's path can be nearest to its box (margin: the widest lane + a box).
    margin = float(widths.max(initial=0.0)) + length + width
    seg = _segments(lanes, st[:, :2].min(axis=0) - margin, st[:, :2].max(axis=0) + margin)
    corners = box_corners(st[:, :2], st[:, 2], length, width)  # [n, 4, 2]
    corner_d, _ = _lane_distances(corners.reshape(-1, 2), seg, num_lanes)
    corner_d = corner_d.reshape(len(idx), 4, num_lanes)
    centre_d, centre_t = _lane_distances(st[:, :2], seg, num_lanes, with_tangent=True)  # [n, L], [n, L, 2]
    half = widths[None, :] / 2.0  # [1, L]
    # Off the drivable area: a corner beyond every lane strip by more than the tolerance.
    outside = np.min(outside_lane_strip(corner_d, half[:, None, :]), axis=2)  # [n, 4]
    off[idx] = off_drivable_area(outside, EVALUATION_TOLERANCE_M)
    # The ego's lane: holds the centre, aligned with the heading; nearest centre line on a tie.
    holds = centre_d <= half
    lane_psi = np.arctan2(centre_t[..., 1], centre_t[..., 0])
    dpsi = np.abs(wrap_angle(st[:, 2:3] - lane_psi))  # [n, L]
    aligned = holds & (dpsi <= ALIGNED_MAX_ANGLE)
    rank = np.where(aligned, centre_d, np.inf)
    best = np.argmin(rank, axis=1)
    has_lane = np.isfinite(rank[np.arange(len(idx)), best])
    rows = np.arange(len(idx))
    d_best, psi_best = centre_d[rows, best], dpsi[rows, best]
    reach = d_best + length / 2.0 * np.abs(np.sin(psi_best)) + width / 2.0 * np.abs(np.cos(psi_best))
    straddling[idx] = ~has_lane | (reach > half[0, best] + STRADDLE_TOLERANCE_M)
    out_lane[idx] = np.where(has_lane, best, -1)
    speed_limit[idx] = np.where(has_lane, limits[best] if len(limits) == num_lanes else np.nan, np.nan)
    # Against the lane direction: step displacement along the best-aligned lane holding the centre.
    step_xy = np.diff(state[:, :2], axis=0)  # [S - 1, 2]
    for r, i in enumerate(idx):
        if i + 1 >= s or not present[i + 1] or not holds[r].any():
            continue
        against[i] = against_direction_m(step_xy[i], centre_t[r][holds[r]])  # the lanes holding the centre
    return RoadOccupancy(out_lane, straddling, off, against, speed_limit)
