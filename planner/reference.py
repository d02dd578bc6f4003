"""The route's lane centre line: projection, local osculating circle, reference speed.

For each planned step the lane residuals (residuals.py) need a reference point
(x_r, y_r, psi_r) and a signed curvature k_r; the lateral and heading residuals are then
measured to the circle of curvature k_r tangent at that point, which is exact on arcs
and lines (a chord's residual is off by up to the sagitta on a curve). We take that circle
through three consecutive polyline vertices around the projection, so a centre line
sampled from a highway-env CircularLane gives its exact radius, and project the query
point onto that circle (not onto the chord, which sits up to the sagitta inside it).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.polyline import nearest_segment, polyline_arclength

from .errors import PlannerInputError

__all__ = ["CentreLine", "LaneReference", "clean_polyline", "lane_reference", "reference_speed", "speed_limit_at",
           "vertex_curvature"]

#: Below this |curvature| [1/m] (radius 1 km) the three vertices count as collinear.
STRAIGHT_CURVATURE = 1e-4
#: Polyline vertices closer than this [m] are merged (duplicates break segment directions).
MIN_VERTEX_SPACING = 1e-6


@dataclass(frozen=True)
class LaneReference:
    """Per-step reference of the lane residuals.

    points: [T, 2] (x_r, y_r) on the local circle; heading: [T] psi_r; curvature: [T] k_r
    (positive when the line turns towards increasing psi); arclength: [T] s along the
    polyline; lateral: [T] signed offset of the query points (left of the line positive,
    in the frame where psi is measured).
    """

    points: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    arclength: np.ndarray
    lateral: np.ndarray


def clean_polyline(line: np.ndarray) -> np.ndarray:
    """Validate a [P, 2] centre line and drop repeated vertices; raise PlannerInputError if unusable."""
    try:
        line = np.asarray(line, dtype=float)
    except (TypeError, ValueError):
        raise PlannerInputError(
            f"PlanningInput.reference_line is not numeric ({type(line).__name__}); expected [P, 2] points") from None
    if line.ndim != 2 or line.shape[1] != 2:
        raise PlannerInputError(
            f"PlanningInput.reference_line has shape {line.shape}; expected [P, 2] centre-line points")
    if not np.all(np.isfinite(line)):
        raise PlannerInputError("PlanningInput.reference_line contains NaN or inf; pass finite centre-line points")
    keep = np.ones(len(line), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(line, axis=0), axis=1) > MIN_VERTEX_SPACING
    line = line[keep]
    if len(line) < 2:
        raise PlannerInputError(
            "PlanningInput.reference_line needs at least 2 distinct points covering the horizon")
    return line


def vertex_curvature(line: np.ndarray) -> np.ndarray:
    """[P] signed curvature of the circle through each vertex and its neighbours (ends copied)."""
    p = len(line)
    k = np.zeros(p)
    if p >= 3:
        a, b, c = line[:-2], line[1:-1], line[2:]
        ab, bc, ac = b - a, c - b, c - a
        cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
        denom = np.linalg.norm(ab, axis=1) * np.linalg.norm(bc, axis=1) * np.linalg.norm(ac, axis=1)
        k[1:-1] = 2.0 * cross / np.maximum(denom, 1e-12)  # Menger curvature
        k[0], k[-1] = k[1], k[-2]
    return k


@dataclass(frozen=True)
class CentreLine:
    """A centre line prepared once for many projections (a plan projects on its line about eight
    times): the vertices [P, 2] without repeated points, their arc lengths [P] and the curvature
    of the circle through each vertex and its neighbours [P] (vertex_curvature)."""

    points: np.ndarray
    arclength: np.ndarray
    curvature: np.ndarray

    @classmethod
    def of(cls, line: np.ndarray) -> "CentreLine":
        points = clean_polyline(line)
        return cls(points, polyline_arclength(points), vertex_curvature(points))


def lane_reference(line: np.ndarray | CentreLine, query: np.ndarray) -> LaneReference:
    """Reference point, heading and curvature on the centre line (points [P, 2], or a CentreLine)
    for each query point [Q, 2]."""
    centre_line = line if isinstance(line, CentreLine) else CentreLine.of(line)
    line = centre_line.points
    query = np.asarray(query, dtype=float)
    seg_idx, frac = nearest_segment(line, query)
    s_vertex = centre_line.arclength
    seg_len = np.diff(s_vertex)
    arclength = s_vertex[seg_idx] + frac * seg_len[seg_idx]
    n = len(line)
    # Centre vertex of the local circle: the nearer end of the segment, kept interior.
    centre = np.where(frac < 0.5, seg_idx, seg_idx + 1)
    centre = np.clip(centre, 1, n - 2) if n >= 3 else np.zeros_like(centre)
    k = centre_line.curvature[centre] if n >= 3 else np.zeros(len(query))
    curved = np.abs(k) >= STRAIGHT_CURVATURE
    # Straight: the line through the segment containing the projection (exact for a polyline).
    s0 = line[seg_idx]
    d = line[seg_idx + 1] - s0
    u = d / np.linalg.norm(d, axis=1, keepdims=True)
    foot = s0 + np.sum((query - s0) * u, axis=1, keepdims=True) * u
    heading = np.arctan2(u[:, 1], u[:, 0])
    if np.any(curved):
        i = centre[curved]
        centre_pt = _circumcentre(line[i - 1], line[i], line[i + 1])  # [C, 2]
        radial = query[curved] - centre_pt
        r = np.linalg.norm(radial, axis=1)
        degenerate = r < 1e-9  # the query sits on the circle's centre: any foot will do
        radial[degenerate] = line[i][degenerate] - centre_pt[degenerate]
        r = np.linalg.norm(radial, axis=1)
        radius = 1.0 / np.abs(k[curved])
        foot[curved] = centre_pt + radial * (radius / r)[:, None]
        # Tangent: radial rotated by +90 deg for a left (k > 0) turn, -90 deg for a right one.
        sign = np.sign(k[curved])
        heading[curved] = np.arctan2(radial[:, 0] * sign, -radial[:, 1] * sign)
    curvature = np.where(curved, k, 0.0)
    normal = np.stack([-np.sin(heading), np.cos(heading)], axis=1)
    lateral = np.sum((query - foot) * normal, axis=1)
    return LaneReference(points=foot, heading=heading, curvature=curvature,
                         arclength=arclength, lateral=lateral)


def _circumcentre(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Centres [C, 2] of the circles through rows of a, b, c [C, 2], relative to b (round-off)."""
    a, c = a - b, c - b
    d = 2.0 * (a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0])
    a2, c2 = np.sum(a * a, axis=1), np.sum(c * c, axis=1)
    ux = (c[:, 1] * a2 - a[:, 1] * c2) / d
    uy = (a[:, 0] * c2 - c[:, 0] * a2) / d
    return b + np.stack([ux, uy], axis=1)


def speed_limit_at(line: np.ndarray, speed_limit, arclength: np.ndarray) -> np.ndarray:
    """Speed limit [m/s] at the given arc lengths; `speed_limit` is a scalar or [P] per vertex."""
    try:
        limit = np.asarray(speed_limit, dtype=float)
    except (TypeError, ValueError):
        raise PlannerInputError(
            f"PlanningInput.speed_limit={speed_limit!r} is not numeric; expected a number or [P] numbers [m/s]") from None
    if limit.ndim == 0:
        if not (np.isfinite(limit) and limit >= 0):
            raise PlannerInputError(f"PlanningInput.speed_limit={float(limit)} must be finite and >= 0 [m/s]")
        return np.full(arclength.shape, float(limit))
    line = np.asarray(line, dtype=float)
    if limit.shape != (len(line),):
        raise PlannerInputError(
            f"PlanningInput.speed_limit has shape {limit.shape}; expected a scalar or "
            f"[P]={len(line)} values, one per reference_line point")
    if not (np.all(np.isfinite(limit)) and np.all(limit >= 0)):
        raise PlannerInputError("PlanningInput.speed_limit must be finite and >= 0 [m/s] at every point")
    keep = np.ones(len(line), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(line, axis=0), axis=1) > MIN_VERTEX_SPACING
    s_vertex = polyline_arclength(line[keep])
    return np.interp(arclength, s_vertex, limit[keep])


def reference_speed(speed_limit: np.ndarray, curvature: np.ndarray, max_lateral_acceleration: float) -> np.ndarray:
    """min(speed limit, sqrt(a_lat_max / |k|)) per step: the progress residual's target speed."""
    with np.errstate(divide="ignore"):
        curve_speed = np.sqrt(max_lateral_acceleration / np.maximum(np.abs(curvature), 1e-12))
    return np.minimum(speed_limit, curve_speed)
