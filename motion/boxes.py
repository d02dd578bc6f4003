"""Oriented vehicle boxes: corners, overlap (separating axes), distance and signed clearance.

A box is centred on the vehicle position (highway-env's reference point) with its length
along the heading. Corners run (front left, front right, rear right, rear left) in units of
(half length, half width): corners 0 and 1 are the front edge. Every function broadcasts over
leading dimensions.
"""
from __future__ import annotations

import numpy as np

from motion.polyline import project_on_segments

#: Corner order around the box, in units of (half length, half width).
_CORNER_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
#: Edge normals are divided by at least this length (a box of zero size).
_MIN_NORMAL_LENGTH = 1e-12


def box_corners(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """Corners [..., 4, 2] of boxes centred at xy [..., 2] with heading [...] and size [...]."""
    xy = np.asarray(xy, dtype=np.float64)
    heading = np.asarray(heading, dtype=np.float64)
    half = np.stack(np.broadcast_arrays(np.asarray(length) / 2.0, np.asarray(width) / 2.0), axis=-1)  # [..., 2]
    local = _CORNER_SIGNS * half[..., None, :]  # [..., 4, 2]
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return xy[..., None, :] + np.stack([x, y], axis=-1)


def _axes(corners: np.ndarray) -> np.ndarray:
    """The two unit edge normals [..., 2, 2] of boxes [..., 4, 2]."""
    e = np.stack([corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 1, :]], axis=-2)
    n = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), _MIN_NORMAL_LENGTH)


def _projections(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Corners of a and b [..., 4, 2] projected on the four edge normals of both: two [..., 4 axes, 4 corners]."""
    axes = np.concatenate([_axes(a), _axes(b)], axis=-2)  # [..., 4 axes, 2]
    return np.einsum("...ck,...ak->...ac", a, axes), np.einsum("...ck,...ak->...ac", b, axes)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether boxes a [..., 4, 2] and b [..., 4, 2] intersect (separating axis theorem) -> [...] bool;
    boxes that touch count as overlapping."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    pa, pb = _projections(a, b)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))  # [..., 4 axes]
    return ~separated.any(-1)


def _corner_edge_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest distance [...] from a corner of one box to an edge of the other, either way round:
    the distance between boxes a, b [..., 4, 2] that do not overlap."""
    a_next, b_next = np.roll(a, -1, axis=-2), np.roll(b, -1, axis=-2)
    # Every corner of one box against every edge of the other: [..., 4 corners, 4 edges].
    d_ab = project_on_segments(a[..., :, None, :], b[..., None, :, :], (b_next - b)[..., None, :, :])[1]
    d_ba = project_on_segments(b[..., :, None, :], a[..., None, :, :], (a_next - a)[..., None, :, :])[1]
    return np.minimum(d_ab.min(axis=(-1, -2)), d_ba.min(axis=(-1, -2)))


def box_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance [...] between boxes a, b [..., 4, 2]; 0 where they overlap."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    return np.where(boxes_overlap(a, b), 0.0, _corner_edge_distance(a, b))


def box_clearance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Signed clearance [...] between boxes a, b [..., 4, 2]: their distance when apart, minus the
    smallest overlap along the four edge normals when they overlap (so clearance <= 0 is contact)."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    pa, pb = _projections(a, b)
    overlap = np.minimum(pa.max(-1) - pb.min(-1), pb.max(-1) - pa.min(-1)).min(-1)  # [...]
    return np.where(overlap > 0, -overlap, _corner_edge_distance(a, b))
