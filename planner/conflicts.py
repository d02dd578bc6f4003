"""Conflicts in the ego's corridor, decided yield or pass before the solve (no pass-through minima).

A hinge on the distance to a neighbour has a minimum beyond the neighbour: once past its
centre, going further lowers the cost (a plan started past a lead car drives through it).
So before the solve the planner decides, per conflict, whether the ego passes or
yields, and a yield becomes a residual in the route's arc length (residuals.py, "yield")
that only grows as the ego progresses: no acceleration can lower it.

How conflicts are chosen, per mode: every mode of every neighbour with probability >=
ConflictSettings.mode_probability_threshold counts on its own (no expected cost: a mode
that is likely enough to be checked is likely enough to yield to). A mode is a conflict
at step t where its predicted box, laid in the route's frame at that step's heading (its
direction of motion, or its current heading where it stands still), reaches into the
ego's corridor: the reference line +- (W_ego / 2 + corridor_buffer). The conflict zone at
t is the box's arc-length extent [s_min, s_max]; its entry point is s_min. A mode is
ignored when at the first step it lies wholly behind the ego's rear (a car closing from
behind, or one crossing behind). Otherwise the ego passes it only if the start plan's rear
is beyond s_max(t) pass_time_margin before every step t at which the mode occupies the
corridor; else it yields: at every step the ego's front must stay standstill_gap +
time_gap * v behind the nearest entry point of a yielded mode at that step or any later
one (the ego never reverses, so a conflict later in the horizon bounds it now too). Steps
whose entry point is already behind the ego's front are left to the footprint residual
(yielding to them is impossible). The decision is fixed during the solve; the safety
check (safety_check.py) judges the result.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import ConflictSettings
from .reference import CentreLine, lane_reference
from .residuals import NO_YIELD_LIMIT


@dataclass(frozen=True)
class CorridorOccupancy:
    """The considered neighbour modes in the route's frame. C candidates, T steps.

    neighbour, mode: [C] indices into the sanitised neighbours; probability [C];
    s_centre, s_min, s_max, lateral: [C, T] arc length of the centre, of the box's rear-most
    and front-most points, and the centre's signed lateral offset; occupied: [C, T] bool, the
    box reaches into the corridor; behind: [C] bool, wholly behind the ego's rear at step 1;
    same_direction: [C] bool, heading within same_direction_angle of the lane at step 1.
    """

    neighbour: np.ndarray
    mode: np.ndarray
    probability: np.ndarray
    s_centre: np.ndarray
    s_min: np.ndarray
    s_max: np.ndarray
    lateral: np.ndarray
    occupied: np.ndarray
    behind: np.ndarray
    same_direction: np.ndarray

    @property
    def size(self) -> int:
        return len(self.neighbour)

    @property
    def closing_from_behind(self) -> np.ndarray:
        """[C] behind the ego, in its corridor, driving its way: ignored by the conflicts and the check."""
        return self.behind & self.same_direction & self.occupied[:, 0]


def corridor_occupancy(line: np.ndarray | CentreLine, traj: np.ndarray, directions: np.ndarray, probs: np.ndarray,
                       valid: np.ndarray, size: np.ndarray, ego_s0: float, ego_size: tuple[float, float],
                       settings: ConflictSettings) -> CorridorOccupancy:
    """Occupancy of the ego's corridor by every neighbour mode with probability >= the threshold.

    line [P, 2] (or a CentreLine); traj [M, K, T, 2] predicted centres; directions [M, K, T, 2] unit headings;
    probs [M, K]; valid [M]; size [M, 2] (length, width); ego_s0 the ego centre's arc length.
    """
    M, K, T, _ = traj.shape
    keep = (probs >= settings.mode_probability_threshold) & valid[:, None] & (probs > 0)
    j_idx, k_idx = np.nonzero(keep)
    C = len(j_idx)
    if C == 0:
        empty = np.zeros((0, T))
        return CorridorOccupancy(j_idx, k_idx, np.zeros(0), empty, empty, empty, empty,
                                 np.zeros((0, T), bool), np.zeros(0, bool), np.zeros(0, bool))
    centres = traj[j_idx, k_idx].reshape(-1, 2)  # [C T, 2]
    ref = lane_reference(line, centres)
    s = ref.arclength.reshape(C, T)
    lat = ref.lateral.reshape(C, T)
    dirs = directions[j_idx, k_idx]  # [C, T, 2]
    rel = np.arctan2(dirs[..., 1], dirs[..., 0]) - ref.heading.reshape(C, T)
    half_len, half_wid = 0.5 * size[j_idx, 0][:, None], 0.5 * size[j_idx, 1][:, None]
    cos_r, sin_r = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    half_s = half_len * cos_r + half_wid * sin_r  # the box's extent along the route
    half_l = half_len * sin_r + half_wid * cos_r  # and across it
    corridor = 0.5 * ego_size[1] + settings.corridor_buffer
    occupied = (lat - half_l < corridor) & (lat + half_l > -corridor)
    s_min, s_max = s - half_s, s + half_s
    behind = s_max[:, 0] < ego_s0 - 0.5 * ego_size[0]
    same_direction = np.cos(rel[:, 0]) >= np.cos(settings.same_direction_angle)
    return CorridorOccupancy(j_idx, k_idx, probs[j_idx, k_idx], s, s_min, s_max, lat, occupied,
                             behind, same_direction)


@dataclass(frozen=True)
class ConflictDecision:
    """One conflict's decision: "yield" or "pass", and the first step it occupies the corridor."""

    neighbour: int
    mode: int
    decision: str
    first_step: int


def decide(occ: CorridorOccupancy, start_arclength: np.ndarray, ego_s0: float, ego_length: float,
           step_s: float, settings: ConflictSettings, braking_arclength: np.ndarray | None = None,
           braking_speed: np.ndarray | None = None) -> tuple[np.ndarray, list[ConflictDecision]]:
    """(yield_limit [T], the decisions) from the start plan's arc lengths start_arclength [T].

    yield_limit[t] is the arc length the ego's centre, plus its speed-dependent gap
    (residuals.py, "yield_gap"), must stay behind at step t; NO_YIELD_LIMIT where nothing is
    yielded to. Where braking at the normal bound from now (braking_arclength, braking_speed
    [T]: the ego centre's arc length and speed) cannot keep the gap, the limit is what that
    braking keeps: a yield never asks for more than the normal range can give (otherwise the
    solver would look for the rest elsewhere, e.g. swerving to shorten its progress).
    """
    T = occ.occupied.shape[1]
    entry = np.full(T, NO_YIELD_LIMIT)
    decisions: list[ConflictDecision] = []
    if occ.size == 0:
        return entry, decisions
    half = 0.5 * ego_length
    # The start plan's rear at time t dt - pass_time_margin (interpolated; before now: never passed).
    times = step_s * np.arange(0, T + 1)
    rear = np.concatenate([[ego_s0], start_arclength]) - half
    query = step_s * np.arange(1, T + 1) - settings.pass_time_margin
    rear_before = np.where(query >= 0, np.interp(query, times, rear), -np.inf)
    front_now = ego_s0 + half
    ignored = occ.behind | occ.closing_from_behind
    for c in range(occ.size):
        steps = np.flatnonzero(occ.occupied[c])
        if ignored[c] or len(steps) == 0:
            continue
        passes = bool(np.all(rear_before[steps] > occ.s_max[c, steps]))
        decisions.append(ConflictDecision(int(occ.neighbour[c]), int(occ.mode[c]),
                                          "pass" if passes else "yield", int(steps[0])))
        if passes:
            continue
        ahead = steps[occ.s_min[c, steps] > front_now]
        entry[ahead] = np.minimum(entry[ahead], occ.s_min[c, ahead])
    # The ego never reverses: an entry point later in the horizon bounds every earlier step.
    limit = np.minimum.accumulate(entry[::-1])[::-1] - half
    if braking_arclength is not None:
        limit = np.maximum(limit, braking_arclength + settings.standstill_gap + settings.time_gap * braking_speed)
    return np.where(entry < NO_YIELD_LIMIT, limit, NO_YIELD_LIMIT), decisions


def nearest_conflict_limit(occ: CorridorOccupancy, ego_s0: float, ego_length: float) -> np.ndarray:
    """[T] yield_limit as if every conflict ahead were yielded to (the car-following start)."""
    T = occ.occupied.shape[1]
    entry = np.full(T, NO_YIELD_LIMIT)
    front_now = ego_s0 + 0.5 * ego_length
    for c in range(occ.size):
        if occ.behind[c] or occ.closing_from_behind[c]:
            continue
        ahead = occ.occupied[c] & (occ.s_min[c] > front_now)
        entry[ahead] = np.minimum(entry[ahead], occ.s_min[c, ahead])
    limit = np.minimum.accumulate(entry[::-1])[::-1]
    return np.where(limit < NO_YIELD_LIMIT, limit - 0.5 * ego_length, NO_YIELD_LIMIT)


def mode_yield_limits(occ: CorridorOccupancy, ego_s0: float, ego_length: float) -> np.ndarray:
    """[C, T] each occupancy row's own nearest_conflict_limit: what yielding to that mode alone
    demands of the ego at each step (NO_YIELD_LIMIT where the mode asks nothing)."""
    return np.stack([nearest_conflict_limit(_row(occ, c), ego_s0, ego_length) for c in range(occ.size)]) \
        if occ.size else np.zeros((0, occ.occupied.shape[1]))


def _row(occ: CorridorOccupancy, c: int) -> CorridorOccupancy:
    """The occupancy of row c alone."""
    return CorridorOccupancy(*(getattr(occ, f)[c:c + 1] for f in (
        "neighbour", "mode", "probability", "s_centre", "s_min", "s_max", "lateral", "occupied", "behind",
        "same_direction")))
