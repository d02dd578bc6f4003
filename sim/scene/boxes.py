"""Oriented vehicle boxes: corners, overlap (separating axes) and distance, vectorised.

Boxes are centred on the vehicle position (highway-env's reference point) with the
heading along the length. Every function broadcasts over leading dimensions.
"""
from __future__ import annotations

import numpy as np

from sim.scene.geometry import project_on_segments

#: Corner order around the box, in units of (half length, half width).
_CORNER_SIGNS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])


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
    """The two edge normals [..., 2, 2] of boxes [..., 4, 2]."""
    e = np.stack([corners[..., 1, :] - corners[..., 0, :], corners[..., 2, :] - corners[..., 1, :]], axis=-2)
    n = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Whether boxes a [..., 4, 2] and b [..., 4, 2] intersect (separating axis theorem) -> [...] bool."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    axes = np.concatenate([_axes(a), _axes(b)], axis=-2)  # [..., 4 axes, 2]
    pa = np.einsum("...ck,...ak->...ac", a, axes)  # [..., 4 axes, 4 corners]
    pb = np.einsum("...ck,...ak->...ac", b, axes)
    separated = (pa.max(-1) < pb.min(-1)) | (pb.max(-1) < pa.min(-1))  # [..., 4 axes]
    return ~separated.any(-1)


def _point_segment_distance(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    return project_on_segments(p, s0, s1 - s0)[1]


def box_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance [...] between boxes a, b [..., 4, 2]; 0 where they overlap."""
    a, b = np.broadcast_arrays(np.asarray(a, np.float64), np.asarray(b, np.float64))
    a_next, b_next = np.roll(a, -1, axis=-2), np.roll(b, -1, axis=-2)
    # Every corner of one box against every edge of the other: [..., 4 corners, 4 edges].
    d_ab = _point_segment_distance(a[..., :, None, :], b[..., None, :, :], b_next[..., None, :, :])
    d_ba = _point_segment_distance(b[..., :, None, :], a[..., None, :, :], a_next[..., None, :, :])
    dist = np.minimum(d_ab.min(axis=(-1, -2)), d_ba.min(axis=(-1, -2)))
    return np.where(boxes_overlap(a, b), 0.0, dist)
