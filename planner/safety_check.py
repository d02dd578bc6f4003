"""The check every returned plan gets: oriented-box clearance to every probable neighbour mode.

Exact geometry, no margin: two rectangles (centre, heading, length, width) overlap unless
one of their four edge normals separates them (separating axis theorem). The clearance of
a pair is the distance between the rectangles when apart (the smallest vertex-to-edge
distance either way) and minus the smallest overlap along the four normals when they
overlap, so clearance <= 0 is a collision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def box_corners(centre: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """[..., 4, 2] corners (counter-clockwise) of rectangles centre [..., 2], heading/length/width [...]."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = 0.5 * np.asarray(length, float), 0.5 * np.asarray(width, float)
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=float)  # [4, 2] in half extents
    lx = local[:, 0] * hl[..., None]
    ly = local[:, 1] * hw[..., None]
    x = centre[..., 0, None] + lx * c[..., None] - ly * s[..., None]
    y = centre[..., 1, None] + lx * s[..., None] + ly * c[..., None]
    return np.stack([x, y], axis=-1)


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def box_clearance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[...] clearance between rectangles with corners a, b [..., 4, 2] (negative: overlap depth)."""
    axes = []
    for box in (a, b):
        for e in (box[..., 1, :] - box[..., 0, :], box[..., 2, :] - box[..., 1, :]):
            axes.append(e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-300))
    overlap = np.full(a.shape[:-2], np.inf)
    for ax in axes:
        pa = np.einsum("...ci,...i->...c", a, ax)
        pb = np.einsum("...ci,...i->...c", b, ax)
        overlap = np.minimum(overlap, np.minimum(pa.max(-1) - pb.min(-1), pb.max(-1) - pa.min(-1)))
    # Apart: the distance is the smallest vertex-to-edge distance, either way round.
    dist = np.full(a.shape[:-2], np.inf)
    for p, q in ((a, b), (b, a)):
        for e in range(4):
            d = _point_segment_distance(p, q[..., e:e + 1, :], q[..., (e + 1) % 4:(e + 1) % 4 + 1, :])
            dist = np.minimum(dist, d.min(-1))
    return np.where(overlap > 0, -overlap, dist)


@dataclass(frozen=True)
class CheckResult:
    passed: bool  #: no considered mode overlaps the plan at any step
    min_clearance: float  #: [m] smallest clearance over the considered modes and steps (inf: none)
    first_overlap_step: int  #: -1 when passed
    overlapping: tuple[tuple[int, int], ...]  #: (neighbour, mode) pairs that overlap


def check_plan(states: np.ndarray, ego_size: tuple[float, float], centres: np.ndarray, headings: np.ndarray,
               sizes: np.ndarray, neighbour: np.ndarray, mode: np.ndarray) -> CheckResult:
    """Clearance of plan states [T, 4] to C neighbour modes: centres [C, T, 2], headings [C, T],
    sizes [C, 2] (length, width); neighbour, mode [C] name them in the result."""
    if len(centres) == 0:
        return CheckResult(True, float("inf"), -1, ())
    T = states.shape[0]
    ego = box_corners(states[:, :2], states[:, 2], np.full(T, ego_size[0]), np.full(T, ego_size[1]))  # [T, 4, 2]
    other = box_corners(centres, headings, np.repeat(sizes[:, :1], T, axis=1), np.repeat(sizes[:, 1:], T, axis=1))
    clearance = box_clearance(np.broadcast_to(ego, other.shape), other)  # [C, T]
    hit = clearance <= 0
    if not hit.any():
        return CheckResult(True, float(clearance.min()), -1, ())
    rows = np.flatnonzero(hit.any(axis=1))
    pairs = tuple((int(neighbour[c]), int(mode[c])) for c in rows)
    return CheckResult(False, float(clearance.min()), int(np.flatnonzero(hit.any(axis=0))[0]), pairs)
