"""Polylines in the plane: arc length, length, and projection of points onto segments and polylines.

Coordinates are highway-env's world frame (x right, y down); a polyline is an array of
vertices [m, 2].
"""
from __future__ import annotations

import numpy as np

#: Squared segment lengths are floored at this before dividing (repeated vertices) [m^2].
MIN_SEGMENT_LENGTH2_M2 = 1e-12
#: Points `nearest_segment` measures at a time (its buffers [NEAREST_CHUNK, segments] stay in cache).
NEAREST_CHUNK = 64


def polyline_arclength(line: np.ndarray) -> np.ndarray:
    """Arc length [m] at each vertex of a polyline [m, 2] (cumulative, starting at 0)."""
    line = np.asarray(line, np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def polyline_length(line: np.ndarray) -> float:
    """Total length [m] of a polyline [m, 2]."""
    return float(np.linalg.norm(np.diff(np.asarray(line, np.float64), axis=0), axis=1).sum())


def project_on_segments(points: np.ndarray, start: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Foot of points on segments `start + t vec`, t in [0, 1] (all [..., 2], broadcast together):
    (t [...], distance to the foot [...])."""
    t = np.clip(((points - start) * vec).sum(-1) / np.maximum((vec * vec).sum(-1), MIN_SEGMENT_LENGTH2_M2), 0.0, 1.0)
    return t, np.linalg.norm(start + t[..., None] * vec - points, axis=-1)


def project_on_segments_xy(px: np.ndarray, py: np.ndarray, sx: np.ndarray, sy: np.ndarray, vx: np.ndarray,
                           vy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`project_on_segments` with x and y as separate arrays (all [...], broadcast together): (t, distance);
    about half the time of [..., 2] arrays reduced over their last axis, for per-step checks of many points."""
    rx, ry = px - sx, py - sy
    t = np.clip((rx * vx + ry * vy) / np.maximum(vx * vx + vy * vy, MIN_SEGMENT_LENGTH2_M2), 0.0, 1.0)
    return t, np.hypot(rx - t * vx, ry - t * vy)


def nearest_segment(line: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index [n], fraction t in [0, 1] [n]) of the segment of the polyline `line` [m, 2] nearest to
    each of points [n, 2], for a line without repeated vertices.

    The same foot as `project_on_segments`, with x and y held as separate [c, S] arrays, NEAREST_CHUNK
    points at a time into reused buffers: a planner step projects thousands of neighbour points on
    its route, and [n, S, 2] arrays reduced over their last axis, or [n, S] temporaries that outgrow
    the cache, take two to three times as long for the same values.
    """
    dx, dy = np.diff(line[:, 0]), np.diff(line[:, 1])  # [S] segment vectors
    seg_len2 = dx * dx + dy * dy
    x0, y0 = line[:-1, 0], line[:-1, 1]
    n, segments = len(points), len(dx)
    index, fraction = np.empty(n, dtype=np.intp), np.empty(n)
    c = max(1, min(NEAREST_CHUNK, n))
    rx, ry, frac, tmp, e2 = (np.empty((c, segments)) for _ in range(5))
    for a in range(0, n, c):
        b = min(a + c, n)
        rx_, ry_, f, t, e = rx[:b - a], ry[:b - a], frac[:b - a], tmp[:b - a], e2[:b - a]
        np.subtract(points[a:b, :1], x0, out=rx_)  # points relative to each segment's start
        np.subtract(points[a:b, 1:2], y0, out=ry_)
        np.multiply(rx_, dx, out=f)  # t = clip((r . d) / |d|^2, 0, 1)
        np.multiply(ry_, dy, out=t)
        np.add(f, t, out=f)
        np.divide(f, seg_len2, out=f)
        np.maximum(f, 0.0, out=f)
        np.minimum(f, 1.0, out=f)
        np.multiply(f, dx, out=t)  # |r - t d|^2
        np.subtract(rx_, t, out=t)
        np.multiply(t, t, out=e)
        np.multiply(f, dy, out=t)
        np.subtract(ry_, t, out=t)
        np.multiply(t, t, out=t)
        np.add(e, t, out=e)
        i = np.argmin(e, axis=1)
        index[a:b], fraction[a:b] = i, f[np.arange(b - a), i]
    return index, fraction


def nearest_segment_among(line: np.ndarray, points: np.ndarray, seg: np.ndarray,
                          valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`nearest_segment` of points [n, 2] on the polyline `line` [m, 2] among each point's segments
    seg [n, c] (indices, ascending; only where `valid` [n, c]): (index [n], fraction [n]), the same as
    `nearest_segment` wherever its nearest segment is among them (each distance computed the same
    way, the first of equal ones taken), for callers that can rule out the others."""
    x, y = line[:, 0], line[:, 1]
    dx, dy = np.diff(x)[seg], np.diff(y)[seg]  # [n, c]
    rx, ry = points[:, :1] - x[seg], points[:, 1:2] - y[seg]
    frac = np.clip((rx * dx + ry * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    ex, ey = rx - frac * dx, ry - frac * dy
    j = np.argmin(np.where(valid, ex * ex + ey * ey, np.inf), axis=1)
    rows = np.arange(len(points))
    return seg[rows, j], frac[rows, j]

def project_on_polyline(
    points: np.ndarray,
    line: np.ndarray,
    arclength: np.ndarray | None = None,
    near_s: float | None = None,
    search_m: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(arc length [n], unsigned lateral distance [n]) of points [n, 2] on the polyline `line` [m, 2].

    Each point goes to its nearest foot on any segment. `arclength` [m] is the line's
    `polyline_arclength` (computed if not given). With `near_s`, only the part of the line
    within `search_m` of arc length `near_s` is searched (a route that passes near itself,
    e.g. a roundabout); a window with fewer than two vertices falls back to the whole line.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    line = np.asarray(line, np.float64)
    if len(line) < 2:
        raise ValueError(f"a polyline needs at least 2 points to project on, got {len(line)}")
    if arclength is None:
        arclength = polyline_arclength(line)
    lo, hi = 0, len(line)
    if near_s is not None:
        if search_m is None:
            raise ValueError("project_on_polyline: near_s needs search_m (the half-width of the searched window [m])")
        lo = max(0, int(np.searchsorted(arclength, near_s - search_m)) - 1)
        hi = min(len(line), int(np.searchsorted(arclength, near_s + search_m)) + 2)
        if hi - lo < 2:
            lo, hi = 0, len(line)
    window = line[lo:hi]
    seg0, seg = window[:-1], np.diff(window, axis=0)  # [S, 2]
    t, d = project_on_segments(pts[:, None, :], seg0[None], seg[None])  # [n, S]
    best = np.argmin(d, axis=1)  # [n]
    rows = np.arange(len(pts))
    seg_len = np.sqrt(np.maximum((seg * seg).sum(-1), MIN_SEGMENT_LENGTH2_M2))  # [S]
    return arclength[lo + best] + t[rows, best] * seg_len[best], d[rows, best]
