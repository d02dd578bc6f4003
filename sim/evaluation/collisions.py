"""The ego's collisions in a logged episode, typed and judged by nuPlan's rules (sim/rules/collisions.py).

A collision is the first step, after the policy took over, at which the ego's box and another
vehicle's box intersect; the same pair counts once (a contact that began during the warm-up is
not the policy's). If highway-env flags the ego crashed with no such overlap in the log, the
vehicle closest to the ego's box at that step is the other party. Its type, fault and energy
come from the two states at first contact and the ego's lane situation then (within one lane or
connected lanes, off the drivable area: sim/evaluation/road_compliance.py).

A STOPPED_EGO collision is never the ego's fault in nuPlan. One with the ego standing inside a
junction's conflict area (its rear axle in it, sim/rules/junctions.py) is reported on its own
line, STOPPED_IN_JUNCTION ("stopped in a junction"): highway-env's traffic does not yield to a
vehicle already inside a junction, so a policy that stops there gets hit, and counting those
with the blameless rest would score a timid policy as safe. `collision_line` gives each
collision its report line (COLLISION_LINES).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.boxes import box_corners, box_distance, boxes_overlap
from sim.loop.episode_log import EpisodeLog
from sim.rules.collisions import (ACTIVE_FRONT, ACTIVE_LATERAL, ACTIVE_REAR, STOPPED_EGO, STOPPED_TRACK, at_fault,
                                  collision_type, ego_delta_v)

#: The report line of a STOPPED_EGO collision inside a junction's conflict area.
STOPPED_IN_JUNCTION = "STOPPED_IN_JUNCTION"
#: Every report line of a collision, in the order of nuPlan's types; STOPPED_EGO counts only the
#: ego's stops outside junctions.
COLLISION_LINES = (STOPPED_EGO, STOPPED_IN_JUNCTION, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL)
#: How the report names each line.
COLLISION_LINE_LABELS = {STOPPED_IN_JUNCTION: "stopped in a junction"}


@dataclass(frozen=True)
class Collision:
    step: int  #: first step the boxes intersect
    other_index: int
    other_id: int
    type: str  #: one of sim.rules.collisions.COLLISION_TYPES
    at_fault: bool
    ego_speed: float
    other_speed: float
    ego_delta_v: float  #: collision energy [m/s]
    in_junction: bool = False  #: the ego's rear axle inside a junction's conflict area at first contact


def collision_line(c: Collision) -> str:
    """The report line of a collision (COLLISION_LINES): its type, STOPPED_IN_JUNCTION for a
    STOPPED_EGO one inside a junction."""
    return STOPPED_IN_JUNCTION if c.type == STOPPED_EGO and c.in_junction else c.type


def after_takeover(active: np.ndarray) -> np.ndarray:
    """[S] bool: steps from the first policy step on (the whole episode if the policy never acted)."""
    if not active.any():
        return np.ones_like(active, dtype=bool)
    out = np.zeros_like(active, dtype=bool)
    out[int(np.argmax(active)):] = True
    return out


def _contacts(log: EpisodeLog) -> list[tuple[int, int]]:
    """(step, other index) of each pair's first box overlap, for overlaps that begin after takeover."""
    ego = log.ego
    state = log["state"].astype(np.float64)
    present = log["present"]
    size = log["vehicle_size"].astype(np.float64)
    others = np.array([j for j in range(log.num_vehicles) if j != ego], int)
    if others.size == 0:
        return []
    ego_box = box_corners(state[:, ego, :2], state[:, ego, 2], size[ego, 0], size[ego, 1])  # [S, 4, 2]
    boxes = box_corners(state[:, others, :2], state[:, others, 2], size[others, 0], size[others, 1])  # [S, n, 4, 2]
    both = present[:, others] & present[:, ego:ego + 1]  # [S, n]
    overlap = np.zeros(both.shape, bool)
    overlap[both] = boxes_overlap(np.broadcast_to(ego_box[:, None], boxes.shape)[both], boxes[both])
    after = after_takeover(log["policy_active"])
    out = []
    for col, j in enumerate(others):
        steps = np.flatnonzero(overlap[:, col])
        if steps.size and after[steps[0]]:
            out.append((int(steps[0]), int(j)))
    return sorted(out)


def _crash_partner(log: EpisodeLog) -> tuple[int, int] | None:
    """(step, other) for a crash flag after takeover with no box overlap: the nearest box then."""
    ego = log.ego
    steps = np.flatnonzero(log["crashed"][:, ego] & after_takeover(log["policy_active"]))
    if steps.size == 0:
        return None
    step = int(steps[0])
    if step > 0 and log["crashed"][step - 1, ego]:
        return None  # crashed since before takeover
    others = np.flatnonzero(log["present"][step])
    others = others[others != ego]
    if others.size == 0:
        return None
    st, size = log["state"][step].astype(np.float64), log["vehicle_size"].astype(np.float64)
    ego_box = box_corners(st[ego, :2], st[ego, 2], size[ego, 0], size[ego, 1])
    boxes = box_corners(st[others, :2], st[others, 2], size[others, 0], size[others, 1])
    return step, int(others[int(np.argmin(box_distance(ego_box[None], boxes)))])


def ego_collisions(log: EpisodeLog, straddling: np.ndarray, off_drivable: np.ndarray,
                   in_junction: np.ndarray | None = None) -> list[Collision]:
    """Every ego collision after takeover, first contact first. straddling (not within one lane or
    connected lanes), off_drivable, in_junction: [S] bool of the ego (in_junction None: never)."""
    contacts = _contacts(log)
    if not contacts:
        partner = _crash_partner(log)
        contacts = [partner] if partner else []
    ego = log.ego
    size = log["vehicle_size"].astype(np.float64)
    out = []
    for step, j in contacts:
        e, o = log["state"][step, ego].astype(np.float64), log["state"][step, j].astype(np.float64)
        kind = collision_type(e, o, size[ego], size[j])
        out.append(Collision(
            step=step, other_index=j, other_id=int(log["vehicle_id"][j]), type=kind,
            at_fault=at_fault(kind, bool(straddling[step]), bool(off_drivable[step])),
            ego_speed=float(e[3]), other_speed=float(o[3]), ego_delta_v=ego_delta_v(e, o),
            in_junction=bool(in_junction[step]) if in_junction is not None else False,
        ))
    return out
