"""The ego's collisions the nuPlan way (nuplan-devkit's `no_ego_at_fault_collisions`), from the log alone.

A collision is the first step, after the policy took over, at which the ego's box and another
vehicle's box intersect; the same pair counts once (a contact that began during the warm-up is
not the policy's). If highway-env flags the ego crashed with no such overlap in the log, the
vehicle closest to the ego's box at that step is the other party. The type comes from the two
states at first contact, tested in this order:

| type            | condition                                                      | at fault |
|-----------------|----------------------------------------------------------------|----------|
| STOPPED_EGO     | the ego's speed <= STOPPED_SPEED_MPS                           | never |
| STOPPED_TRACK   | the other's speed <= STOPPED_SPEED_MPS                         | always |
| ACTIVE_REAR     | the other's centre is behind the ego's rear axle               | never |
| ACTIVE_FRONT    | the other's box touches the ego's front edge                   | always |
| ACTIVE_LATERAL  | anything else                                                  | only while the ego straddles lanes or is off the drivable area |

highway-env's kinematic bicycle puts the rear axle half a length behind the centre
(`Vehicle.step`: slip angle arctan(tan(delta) / 2), l_r = LENGTH / 2), i.e. at the rear edge.

Collision energy: the ego's delta-v, m_o / (m_e + m_o) * |v_e - v_o| (velocity vectors:
sqrt(v_e^2 + v_o^2 - 2 v_e v_o cos(psi_e - psi_o))), both masses VEHICLE_MASS_KG.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim.loop.episode_log import EpisodeLog
from motion.boxes import box_corners, box_distance, boxes_overlap

#: nuPlan: a vehicle slower than this is stopped [m/s].
STOPPED_SPEED_MPS = 0.05
#: Mass of every vehicle in the collision energy [kg].
VEHICLE_MASS_KG = 2000.0
#: highway-env's rear axle behind the box centre, as a fraction of the length.
REAR_AXLE_BEHIND_CENTRE = 0.5

STOPPED_EGO = "STOPPED_EGO"
STOPPED_TRACK = "STOPPED_TRACK"
ACTIVE_REAR = "ACTIVE_REAR"
ACTIVE_FRONT = "ACTIVE_FRONT"
ACTIVE_LATERAL = "ACTIVE_LATERAL"
#: Every type, in the order they are tested.
COLLISION_TYPES = (STOPPED_EGO, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL)


@dataclass(frozen=True)
class Collision:
    step: int  #: first step the boxes intersect
    other_index: int
    other_id: int
    type: str  #: one of COLLISION_TYPES
    at_fault: bool
    ego_speed: float
    other_speed: float
    ego_delta_v: float  #: collision energy [m/s]


def ego_delta_v(ego: np.ndarray, other: np.ndarray, ego_mass: float = VEHICLE_MASS_KG,
                other_mass: float = VEHICLE_MASS_KG) -> float:
    """The ego's delta-v [m/s] of a collision between states [x, y, psi, v]."""
    ve, vo = float(ego[3]), float(other[3])
    closing = ve * ve + vo * vo - 2.0 * ve * vo * np.cos(float(ego[2]) - float(other[2]))
    return float(other_mass / (ego_mass + other_mass) * np.sqrt(max(0.0, closing)))


def collision_type(ego: np.ndarray, other: np.ndarray, ego_size: np.ndarray, other_size: np.ndarray) -> str:
    """nuPlan's type of a contact between states [x, y, psi, v] of boxes of size [length, width]."""
    if abs(float(ego[3])) <= STOPPED_SPEED_MPS:
        return STOPPED_EGO
    if abs(float(other[3])) <= STOPPED_SPEED_MPS:
        return STOPPED_TRACK
    c, s = np.cos(ego[2]), np.sin(ego[2])
    lon = c * (other[0] - ego[0]) + s * (other[1] - ego[1])
    if lon < -REAR_AXLE_BEHIND_CENTRE * float(ego_size[0]):
        return ACTIVE_REAR
    ego_box = box_corners(ego[:2], ego[2], ego_size[0], ego_size[1])  # [4, 2], corners 0 and 1 are the front
    # The front edge as a degenerate box (its corners 0, 1, 1, 0): the separating-axis test then
    # checks the edge's normal and the other box's axes, which decides segment-box intersection.
    front_edge = ego_box[[0, 1, 1, 0]]
    other_box = box_corners(other[:2], other[2], other_size[0], other_size[1])
    if bool(boxes_overlap(front_edge, other_box)):
        return ACTIVE_FRONT
    return ACTIVE_LATERAL


def at_fault(kind: str, straddling: bool, off_drivable: bool) -> bool:
    """nuPlan's fault of a collision type, given the ego's lane situation at first contact."""
    if kind in (STOPPED_EGO, ACTIVE_REAR):
        return False
    if kind in (STOPPED_TRACK, ACTIVE_FRONT):
        return True
    if kind == ACTIVE_LATERAL:
        return bool(straddling or off_drivable)
    raise ValueError(f"collision type {kind!r} is unknown; expected one of {', '.join(COLLISION_TYPES)}")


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


def ego_collisions(log: EpisodeLog, straddling: np.ndarray, off_drivable: np.ndarray) -> list[Collision]:
    """Every ego collision after takeover, first contact first. straddling, off_drivable: [S] bool of the ego."""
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
        ))
    return out
