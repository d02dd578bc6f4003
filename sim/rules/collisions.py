"""nuPlan's collision rules (nuplan-devkit's `no_ego_at_fault_collisions`): the type of a contact
between the ego and another vehicle, whether the ego is at fault for it, and its energy.

The type comes from the two states at first contact, tested in this order:

| type            | condition                                                      | at fault |
|-----------------|----------------------------------------------------------------|----------|
| STOPPED_EGO     | the ego's speed <= STOPPED_SPEED_MPS                           | never |
| STOPPED_TRACK   | the other's speed <= STOPPED_SPEED_MPS                         | always |
| ACTIVE_REAR     | `is_agent_behind`: the other's centre more than 150 degrees off the ego's heading, seen from its rear axle | never |
| ACTIVE_FRONT    | the other's box touches the ego's front edge                   | always |
| ACTIVE_LATERAL  | anything else                                                  | only while the ego is not within one lane or connected lanes (`in_common_or_connected_lanes`, sim/evaluation/road_compliance.py) |

nuPlan's angles (`is_agent_ahead`, `is_agent_behind` of nuplan-devkit's IDM utilities): the angle
between the ego's heading and the direction from its rear axle to the other's centre, in [0, 180]
degrees; "ahead" below AHEAD_MAX_ANGLE_DEG (TTC's lead and crossing agents), "behind" above
BEHIND_MIN_ANGLE_DEG (a 60-degree cone behind the rear axle). A centre exactly on the rear axle
is neither (nuPlan's angle is undefined there).

Where the rear axle lies depends on the vehicle model: highway-env's kinematic bicycle
(highway_env.vehicle.kinematics.Vehicle.step: slip angle arctan(tan(delta) / 2), the heading rate
v sin(beta) / (LENGTH / 2), i.e. l_r = l_f = LENGTH / 2 about the centre) puts it half a length
behind the centre, at the rear edge: 2.5 m behind the centre of our 5 m cars
(HIGHWAY_ENV_REAR_AXLE_FRACTION, what the episode metrics and PDM-Closed's scorer use; nuPlan's
vehicle has it 1.46 m behind the centre).

Collision energy: the ego's delta-v, m_o / (m_e + m_o) * |v_e - v_o| (velocity vectors:
sqrt(v_e^2 + v_o^2 - 2 v_e v_o cos(psi_e - psi_o))), both masses VEHICLE_MASS_KG.

PDM-Closed's scorer classifies each simulated first contact with `collision_type` and `at_fault`.
"""
from __future__ import annotations

import numpy as np

from motion.boxes import box_corners, boxes_overlap

#: nuPlan: a vehicle this slow or slower is stopped [m/s].
STOPPED_SPEED_MPS = 0.05
#: Mass of every vehicle in the collision energy [kg].
VEHICLE_MASS_KG = 2000.0
#: highway-env's rear axle behind the box centre, as a fraction of the length.
HIGHWAY_ENV_REAR_AXLE_FRACTION = 0.5
#: nuPlan's `is_agent_ahead` tolerance: at most this far off the ego's heading [deg].
AHEAD_MAX_ANGLE_DEG = 30.0
#: nuPlan's `is_agent_behind` tolerance: more than this off the ego's heading [deg].
BEHIND_MIN_ANGLE_DEG = 150.0

STOPPED_EGO = "STOPPED_EGO"
STOPPED_TRACK = "STOPPED_TRACK"
ACTIVE_REAR = "ACTIVE_REAR"
ACTIVE_FRONT = "ACTIVE_FRONT"
ACTIVE_LATERAL = "ACTIVE_LATERAL"
#: Every type, in the order they are tested.
COLLISION_TYPES = (STOPPED_EGO, STOPPED_TRACK, ACTIVE_REAR, ACTIVE_FRONT, ACTIVE_LATERAL)


def is_stopped(speed: np.ndarray | float) -> np.ndarray:
    """Whether a vehicle of `speed` [...] [m/s] counts as stopped: |v| <= STOPPED_SPEED_MPS."""
    return np.abs(speed) <= STOPPED_SPEED_MPS


def longitudinal_offset(relative_xy: np.ndarray, heading: np.ndarray | float) -> np.ndarray:
    """How far ahead of the ego [...] [m] a point lies, along the ego's heading [...], from its
    position relative to the ego's centre, relative_xy [..., 2]."""
    return relative_xy[..., 0] * np.cos(heading) + relative_xy[..., 1] * np.sin(heading)


def behind_rear_axle(longitudinal_m: np.ndarray | float, rear_axle_behind_centre_m: np.ndarray | float) -> np.ndarray:
    """Whether a point `longitudinal_m` [...] ahead of the ego's centre lies behind its rear axle
    (a half-plane; the collision and TTC rules use nuPlan's cone, `is_agent_behind`)."""
    return np.asarray(longitudinal_m) < -np.asarray(rear_axle_behind_centre_m)


def rear_axle_xy(xy: np.ndarray, heading: np.ndarray | float, behind_centre_m: np.ndarray | float) -> np.ndarray:
    """The rear axle [..., 2] of vehicles centred at xy [..., 2] with heading [...]."""
    heading = np.asarray(heading, np.float64)
    back = np.asarray(behind_centre_m, np.float64)
    return np.asarray(xy, np.float64) - back[..., None] * np.stack([np.cos(heading), np.sin(heading)], axis=-1)


def agent_relative_angle(axle_xy: np.ndarray, heading: np.ndarray | float, other_xy: np.ndarray) -> np.ndarray:
    """nuPlan's angle [...] [rad, 0..pi] between the ego's heading [...] and the direction from its
    rear axle axle_xy [..., 2] to the other's centre other_xy [..., 2] (broadcast); NaN where they coincide."""
    rel = np.asarray(other_xy, np.float64) - np.asarray(axle_xy, np.float64)
    norm = np.linalg.norm(rel, axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = (rel[..., 0] * np.cos(heading) + rel[..., 1] * np.sin(heading)) / norm
    return np.arccos(np.clip(cos, -1.0, 1.0))


def is_agent_ahead(axle_xy: np.ndarray, heading: np.ndarray | float, other_xy: np.ndarray,
                   max_angle_deg: float = AHEAD_MAX_ANGLE_DEG) -> np.ndarray:
    """nuPlan's `is_agent_ahead` [...] bool: the other's centre within `max_angle_deg` of the heading."""
    with np.errstate(invalid="ignore"):
        return agent_relative_angle(axle_xy, heading, other_xy) < np.deg2rad(max_angle_deg)


def is_agent_behind(axle_xy: np.ndarray, heading: np.ndarray | float, other_xy: np.ndarray,
                    min_angle_deg: float = BEHIND_MIN_ANGLE_DEG) -> np.ndarray:
    """nuPlan's `is_agent_behind` [...] bool: the other's centre more than `min_angle_deg` off the heading."""
    with np.errstate(invalid="ignore"):
        return agent_relative_angle(axle_xy, heading, other_xy) > np.deg2rad(min_angle_deg)


def collision_type(ego: np.ndarray, other: np.ndarray, ego_size: np.ndarray, other_size: np.ndarray) -> str:
    """nuPlan's type of a contact between states [x, y, psi, v] of boxes of size [length, width],
    the ego's rear axle where highway-env's bicycle has it."""
    if is_stopped(float(ego[3])):
        return STOPPED_EGO
    if is_stopped(float(other[3])):
        return STOPPED_TRACK
    rear_axle_behind = HIGHWAY_ENV_REAR_AXLE_FRACTION * float(ego_size[0])
    axle = rear_axle_xy(np.asarray(ego[:2], np.float64), float(ego[2]), rear_axle_behind)
    if bool(is_agent_behind(axle, float(ego[2]), np.asarray(other[:2], np.float64))):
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
    """nuPlan's fault of a collision type, given the ego's lane situation at first contact
    (`classify_at_fault_collisions`: a lateral contact is the ego's while it is not within one lane or
    connected lanes, which covers a corner off the lanes; `straddling` is that test, `off_drivable`
    any further off-road flag)."""
    if kind in (STOPPED_EGO, ACTIVE_REAR):
        return False
    if kind in (STOPPED_TRACK, ACTIVE_FRONT):
        return True
    if kind == ACTIVE_LATERAL:
        return bool(straddling or off_drivable)
    raise ValueError(f"collision type {kind!r} is unknown; expected one of {', '.join(COLLISION_TYPES)}")


def ego_delta_v(ego: np.ndarray, other: np.ndarray, ego_mass: float = VEHICLE_MASS_KG,
                other_mass: float = VEHICLE_MASS_KG) -> float:
    """The ego's delta-v [m/s] of a collision between states [x, y, psi, v]."""
    ve, vo = float(ego[3]), float(other[3])
    closing = ve * ve + vo * vo - 2.0 * ve * vo * np.cos(float(ego[2]) - float(other[2]))
    return float(other_mass / (ego_mass + other_mass) * np.sqrt(max(0.0, closing)))

