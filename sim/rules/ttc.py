"""nuPlan's time-to-collision rule: the ego and the others projected at constant velocity; the TTC
is the first projected time at which the ego's box overlaps another's, and a TTC within
TTC_BOUND_S is a violation.

- `time_to_collision_at`: the episode metrics' TTC of one logged step, the projections sampled
  every TTC_STEP_S from TTC_STEP_S up to, not including, TTC_HORIZON_S (nuPlan's
  `np.arange(step, horizon, step)`), each vehicle at its heading and speed, the ego's box from its
  centre. nuPlan's agent set (`extract_tracks_info_excluding_collided_tracks`): the agents whose
  centre is ahead of the ego as seen from its rear axle (`is_agent_ahead`, within 30 degrees of its
  heading), and, while the ego is not within one lane or connected lanes (changing lanes) or its
  rear axle is inside an intersection (`lateral_too`), every agent not behind it
  (`is_agent_behind`, beyond 150 degrees). Vehicles the ego has collided with are skipped (nuPlan
  drops them from the collision on; the caller passes the others, and the one overlapping now is
  that collision), and a stopped ego (speed <= TTC_STOPPED_SPEED_MPS) has none. nuPlan sets the
  TTC of a step with an at-fault collision to 0: the caller does (sim/evaluation/metrics.py).

PDM-Closed's scorer applies the same agent set (`is_agent_ahead`, `is_agent_behind`) to its
proposals in tuplan_garage's own form (sim/loop/policies/pdm_closed/scorer.py: each state's box
moved by 0 to 0.9 s against the forecasts then).
"""
from __future__ import annotations

import numpy as np

from motion.boxes import box_corners, boxes_overlap
from sim.rules.collisions import HIGHWAY_ENV_REAR_AXLE_FRACTION, is_agent_ahead, is_agent_behind, rear_axle_xy

#: nuPlan: a TTC within this is a violation [s].
TTC_BOUND_S = 0.95
#: nuPlan's constant-velocity projection: horizon and step [s].
TTC_HORIZON_S = 3.0
TTC_STEP_S = 0.1
#: nuPlan treats the ego as stopped (no TTC) at or below this speed [m/s].
TTC_STOPPED_SPEED_MPS = 5e-3


def projection_times(horizon_s: float = TTC_HORIZON_S, step_s: float = TTC_STEP_S) -> np.ndarray:
    """nuPlan's projected times [H] [s]: step, 2 step, ... below the horizon (0.1 .. 2.9 s)."""
    return np.arange(step_s, horizon_s, step_s)


def ttc_agents(ego: np.ndarray, ego_size: np.ndarray, others: np.ndarray, lateral_too: bool) -> np.ndarray:
    """nuPlan's TTC agent set [n] bool among others [n, 4] for the ego's state [4] and size [2]:
    ahead of its rear axle, or, with `lateral_too`, not behind it."""
    axle = rear_axle_xy(ego[:2], ego[2], HIGHWAY_ENV_REAR_AXLE_FRACTION * ego_size[0])
    ahead = is_agent_ahead(axle, ego[2], others[:, :2])
    return ahead | (bool(lateral_too) & ~is_agent_behind(axle, ego[2], others[:, :2]))


def time_to_collision_at(ego: np.ndarray, ego_size: np.ndarray, others: np.ndarray, others_size: np.ndarray,
                         times: np.ndarray, lateral_too: bool = False) -> float:
    """The ego's TTC [s] (inf: none within the projected `times` [H]) from its state [4] (x, y, psi, v)
    and size [2] (length, width) and the other vehicles' states [n, 4] and sizes [n, 2]; `lateral_too`:
    the ego changes lanes or is in an intersection (see the module docstring)."""
    if ego[3] <= TTC_STOPPED_SPEED_MPS or len(others) == 0:
        return np.inf
    # Only vehicles whose boxes can meet within the last projected time are projected.
    reach = (abs(ego[3]) + np.abs(others[:, 3])) * float(times[-1]) + 0.5 * (
        np.hypot(*ego_size) + np.hypot(others_size[:, 0], others_size[:, 1]))
    ego_box0 = box_corners(ego[:2], ego[2], ego_size[0], ego_size[1])
    other_box0 = box_corners(others[:, :2], others[:, 2], others_size[:, 0], others_size[:, 1])
    overlapping = boxes_overlap(ego_box0[None], other_box0)
    near = np.linalg.norm(others[:, :2] - ego[:2], axis=1) < reach
    keep = near & ~overlapping & ttc_agents(ego, ego_size, others, lateral_too)
    others, others_size = others[keep], others_size[keep]
    if len(others) == 0:
        return np.inf
    ego_xy = ego[:2] + times[:, None] * ego[3] * np.array([np.cos(ego[2]), np.sin(ego[2])])  # [H, 2]
    ego_boxes = box_corners(ego_xy, np.full(len(times), ego[2]), ego_size[0], ego_size[1])  # [H, 4, 2]
    vel = others[:, 3:4] * np.stack([np.cos(others[:, 2]), np.sin(others[:, 2])], axis=-1)  # [n, 2]
    o_xy = others[None, :, :2] + times[:, None, None] * vel[None]  # [H, n, 2]
    o_boxes = box_corners(o_xy, np.broadcast_to(others[:, 2], o_xy.shape[:2]), others_size[:, 0], others_size[:, 1])
    hit_any = boxes_overlap(ego_boxes[:, None], o_boxes).any(axis=1)  # [H]
    return float(times[int(np.argmax(hit_any))]) if hit_any.any() else np.inf


def ttc_within_bound(min_ttc_s: float) -> bool:
    """Whether a TTC passes nuPlan's check: beyond TTC_BOUND_S."""
    return bool(min_ttc_s > TTC_BOUND_S)

