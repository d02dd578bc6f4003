"""Plane geometry on polylines and angles, in highway-env's world frame (x right, y down).

The one home of angle wrapping, polyline arc length and point-to-polyline projection for
`sim`: the route tracker (sim/scene/route.py), the lane map (sim/scene/lanes.py) and the
closed-loop metrics (sim/evaluation/metrics.py) all use these.
"""
from __future__ import annotations

import numpy as np

#: Squared segment lengths are floored at this before dividing (repeated vertices) [m^2].
MIN_SEGMENT_LENGTH2_M2 = 1e-12


def wrap_angle(angle: np.ndarray | float) -> np.ndarray:
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def polyline_arclength(line: np.ndarray) -> np.ndarray:
    """Arc length [m] at each vertex of a polyline [m, 2] (cumulative, starting at 0)."""
    line = np.asarray(line, np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])


def polyline_length(line: np.ndarray) -> float:
    """Total length [m] of a polyline [m, 2]."""
    return float(np.linalg.norm(np.diff(np.asarray(line, np.float64), axis=0), axis=1).sum())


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
    seg_len2 = np.maximum((seg**2).sum(1), MIN_SEGMENT_LENGTH2_M2)  # [S]
    t = np.clip(((pts[:, None, :] - seg0[None]) * seg[None]).sum(-1) / seg_len2[None], 0.0, 1.0)  # [n, S]
    d = np.linalg.norm(seg0[None] + t[..., None] * seg[None] - pts[:, None, :], axis=-1)  # [n, S]
    best = np.argmin(d, axis=1)  # [n]
    rows = np.arange(len(pts))
    return arclength[lo + best] + t[rows, best] * np.sqrt(seg_len2[best]), d[rows, best]
