"""The check every returned plan gets: oriented-box clearance to every probable neighbour mode.

Exact geometry, no margin (motion.boxes): two rectangles (centre, heading, length, width)
overlap unless one of their four edge normals separates them (separating axis theorem). The
clearance of a pair is the distance between the rectangles when apart (the smallest
vertex-to-edge distance either way) and minus the smallest overlap along the four normals when
they overlap, so clearance <= 0 is a collision.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.boxes import box_clearance, box_corners


@dataclass(frozen=True)
class CheckResult:
    passed: bool  #: no considered mode overlaps the plan at any step
    min_clearance: float  #: [m] smallest clearance over the considered modes and steps (inf: none)
    first_overlap_step: int  #: -1 when passed
    overlapping: tuple[tuple[int, int], ...]  #: (neighbour, mode) pairs that overlap
    #: the steps at which each pair of `overlapping` overlaps
    overlap_steps: tuple[tuple[int, ...], ...] = ()

    @property
    def first_overlapping(self) -> tuple[tuple[int, int], ...]:
        """(neighbour, mode) pairs that overlap at first_overlap_step."""
        return tuple(p for p, steps in zip(self.overlapping, self.overlap_steps) if self.first_overlap_step in steps)


def check_plan(states: np.ndarray, ego_size: tuple[float, float], centres: np.ndarray, headings: np.ndarray,
               sizes: np.ndarray, neighbour: np.ndarray, mode: np.ndarray) -> CheckResult:
    """Clearance of plan states [T, 4] to C neighbour modes: centres [C, T, 2], headings [C, T],
    sizes [C, 2] (length, width); neighbour, mode [C] name them in the result. Exact for every
    overlap and for the smallest clearance; far pairs are bounded, not measured."""
    if len(centres) == 0:
        return CheckResult(True, float("inf"), -1, ())
    T = states.shape[0]
    C = len(centres)
    # Only pairs that can overlap or hold the smallest clearance get the exact test. Between
    # boxes that do not overlap, the distance is at least the centre distance less both
    # circumradii (lower) and at most it less both half widths (the inscribed discs; upper).
    # The smallest clearance is at most max(0, the smallest upper bound), so a pair whose lower
    # bound exceeds that neither overlaps nor is the closest.
    centre_distance = np.linalg.norm(centres - states[None, :, :2], axis=2)  # [C, T]
    ego_length, ego_width = ego_size
    radii = 0.5 * np.hypot(ego_length, ego_width) + 0.5 * np.hypot(sizes[:, 0], sizes[:, 1])  # [C]
    half_widths = 0.5 * ego_width + 0.5 * sizes[:, 1]  # [C]
    lower = centre_distance - radii[:, None]
    bound = max(float(np.min(centre_distance - half_widths[:, None])), 0.0)
    near_c, near_t = np.nonzero(lower <= bound)  # [N] pairs tested exactly
    ego = box_corners(states[near_t, :2], states[near_t, 2], np.full(len(near_t), ego_length),
                      np.full(len(near_t), ego_width))  # [N, 4, 2]
    other = box_corners(centres[near_c, near_t], headings[near_c, near_t], sizes[near_c, 0], sizes[near_c, 1])
    clearance = np.full((C, T), np.inf)
    clearance[near_c, near_t] = box_clearance(ego, other)
    clearance = np.where(np.isinf(clearance), lower, clearance)  # [C, T] exact where it can matter
    hit = clearance <= 0
    if not hit.any():
        return CheckResult(True, float(clearance.min()), -1, ())
    rows = np.flatnonzero(hit.any(axis=1))
    pairs = tuple((int(neighbour[c]), int(mode[c])) for c in rows)
    steps = tuple(tuple(int(t) for t in np.flatnonzero(hit[c])) for c in rows)
    return CheckResult(False, float(clearance.min()), int(np.flatnonzero(hit.any(axis=0))[0]), pairs, steps)


def closes_from_behind(ego_state: np.ndarray, ego_length: float, other_centre: np.ndarray,
                       other_velocity: np.ndarray) -> bool:
    """Whether a vehicle in contact with the ego (state [4] x, y, psi, v) runs into it from behind:
    its centre behind the ego's rear edge (highway-env's rear axle; nuPlan's ACTIVE_REAR, never
    the ego's fault) and faster than the ego along the ego's heading."""
    axis = np.array([np.cos(ego_state[2]), np.sin(ego_state[2])])
    behind = float((other_centre - ego_state[:2]) @ axis) < -0.5 * ego_length
    return behind and float(other_velocity @ axis) > float(ego_state[3])


def path_velocities(path: np.ndarray, step_s: float) -> np.ndarray:
    """[T, 2] velocity of a predicted path [T, 2] over each step into it (the first step's: over
    the next, the current position not being part of the path)."""
    return np.diff(path, axis=0, prepend=(2 * path[0] - path[1])[None]) / step_s
