"""PDM-Closed's proposals (tuplan_garage's PDMGenerator and PDMSimulator).

1. Paths: the centre line and its copies shifted by `PdmConfig.lateral_offsets` (each a line of its
   own arc length).
2. References: along each path, IDM (motion/idm.py, the published constants) for each target speed
   (`PdmConfig.speed_fractions` of the lane's speed limit) moves the ego's rear axle; the leading
   agent is the forecast box nearest to the ego's box among those ahead that touch the path's
   driving corridor (the path buffered by half the ego's width, as far as the fastest target speed
   reaches in 8 s), looked up every `leader_update_steps` steps. The gap is the distance between
   the boxes (floored at the minimum gap), the leader's speed its speed along the ego's heading.
   A reference is the path's pose at each step's progress.
3. Simulation: nuPlan's LQR tracker (motion/lqr_tracker.py) follows each reference with nuPlan's
   kinematic bicycle and its actuator lags (motion/bicycle.lagged_bicycle_step), from the ego's
   state and the acceleration and steering it applied last step; the states are converted to
   highway-env's centre reference point for scoring.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.bicycle import (HIGHWAY_ENV_WHEELBASE, LAGGED_STATE_DIM, centre_from_rear_axle, lagged_bicycle_step,
                            rear_axle_from_centre)
from motion.boxes import box_corners, box_distance
from motion.idm import desired_gap, idm_acceleration
from motion.lqr_tracker import LqrTracker
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.config import IdmParameters, PdmConfig
from sim.loop.policies.pdm_closed.forecast import Forecast

#: The agents looked at for a path's leader: within this much more than the corridors' reach [m].
CORRIDOR_MARGIN_M = 2.0
#: IDM's target speed is floored at this (no division by 0) [m/s].
MIN_IDM_TARGET_MPS = 1e-3


@dataclass
class Proposals:
    """Simulated proposals, P of them, H steps: centre states [P, H + 1, 4] (x, y, psi, v; the current
    state first), the lagged bicycle's states [P, H + 1, 6] (rear axle, with the applied
    acceleration and steering angle), the applied controls [P, H, 2] (acceleration, steering
    angle), the references [P, H + 1, 3] (rear-axle poses), offsets, target speeds and path index [P],
    and each centre state's arc length along the centre line [P, H + 1]."""

    states: np.ndarray
    bicycle: np.ndarray
    controls: np.ndarray
    reference: np.ndarray
    offsets: np.ndarray
    target_speeds: np.ndarray
    path: np.ndarray
    arclength: np.ndarray


@dataclass
class _Leaders:
    """The leading agent of each proposal at one step: progress, speed and rear length [P]."""

    progress: np.ndarray
    speed: np.ndarray
    rear_length: np.ndarray


@dataclass
class _StepAgents:
    """The agents near the corridors at one leader update: centres [m, 2], boxes [m, 4, 2], headings
    and speeds [m], and per path whether each touches its corridor and its centre's arc length
    ([n paths, m] each)."""

    centres: np.ndarray
    boxes: np.ndarray
    heading: np.ndarray
    speed: np.ndarray
    touching: np.ndarray
    arclength: np.ndarray


def _corridor_agents(path: CentreLine, corners: np.ndarray, corridor: tuple[float, float], half_width: float,
                     window: tuple[float, float]) -> np.ndarray:
    """Which agent boxes (corners [M, 4, 2]) touch the path's corridor between arc lengths `corridor`
    (the corners projected on the segments within `window`)."""
    s_from, s_to = corridor
    s, lateral = path.project(corners, window)  # [M, 4]
    across = (np.abs(lateral) <= half_width).any(-1) | ((lateral.min(-1) < 0) & (lateral.max(-1) > 0))
    along = (s.max(-1) >= s_from) & (s.min(-1) <= s_to)
    return across & along


def _step_agents(paths: list[CentreLine], corridors: list[tuple[float, float]], half_width: float,
                 agents: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]) -> list[_StepAgents]:
    """The agents (centres, boxes, headings, speeds) of every leader update, each path's corridor test
    and arc lengths included: the projections of all updates at once (each point's projection
    is its own, so the batch changes no value)."""
    counts = [len(a[0]) for a in agents]
    ends = np.cumsum(counts)[:-1]
    corners = np.concatenate([a[1] for a in agents]) if agents else np.zeros((0, 4, 2))
    centres = np.concatenate([a[0] for a in agents]) if agents else np.zeros((0, 2))
    touching = np.zeros((len(paths), len(corners)), bool)
    arclength = np.zeros((len(paths), len(corners)))
    for i, path in enumerate(paths):
        if len(corners) == 0:
            break
        window = (corridors[i][0] - CORRIDOR_MARGIN_M, corridors[i][1] + CORRIDOR_MARGIN_M)
        touching[i] = _corridor_agents(path, corners, corridors[i], half_width, window)
        if touching[i].any():
            arclength[i], _ = path.project(centres, window)
    return [_StepAgents(*a, touching=t, arclength=s) for a, t, s in
            zip(agents, np.split(touching, ends, axis=1), np.split(arclength, ends, axis=1))]


def _leaders(paths: list[CentreLine], path_of: np.ndarray, rows_of: list[np.ndarray], progress: np.ndarray,
             agents: _StepAgents, ego_size: tuple[float, float], wheelbase: float, leaders: _Leaders) -> None:
    """Fills `leaders` of every proposal (along paths[path_of], the rows of each path `rows_of`, at
    rear-axle progress [P]) from the agents near the corridors at the step."""
    length, width = ego_size
    leaders.progress[:] = np.array([p.arclength[-1] for p in paths])[path_of]
    leaders.speed[:] = 0.0
    leaders.rear_length[:] = 0.5 * length
    boxes = agents.boxes
    if len(boxes) == 0:
        return
    eligible = np.zeros((len(progress), len(boxes)), bool)  # [P, m]: in the path's corridor and ahead
    for i in range(len(paths)):
        rows = np.flatnonzero(path_of == i)
        if agents.touching[i].any() and len(rows):
            eligible[rows] = agents.touching[i][None] & (agents.arclength[i][None] > progress[rows, None])
    if not eligible.any():
        return
    cols = np.flatnonzero(eligible.any(0))
    rows = np.flatnonzero(eligible.any(1))
    ego_pose = _poses(paths, rows_of, progress)  # [P, 3] the rear axles' poses on their paths
    centre = ego_pose[rows, :2] + 0.5 * wheelbase * np.stack([np.cos(ego_pose[rows, 2]), np.sin(ego_pose[rows, 2])], -1)
    ego_box = box_corners(centre, ego_pose[rows, 2], length, width)  # [r, 4, 2]
    gap = np.where(eligible[np.ix_(rows, cols)], box_distance(ego_box[:, None], boxes[cols][None]), np.inf)
    j = np.argmin(gap, axis=1)
    nearest = cols[j]
    leaders.progress[rows] = progress[rows] + gap[np.arange(len(rows)), j]
    leaders.rear_length[rows] = 0.0
    leaders.speed[rows] = agents.speed[nearest] * np.cos(agents.heading[nearest] - ego_pose[rows, 2])


def idm_step(progress: np.ndarray, speed: np.ndarray, leaders: _Leaders, target: np.ndarray, idm: IdmParameters,
             dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One step of the published IDM along the paths: (progress, speed) [P] -> the next ones. The gap
    to the leader is floored at the minimum gap, the acceleration clipped to [-b, a]; the speed is
    held at 0 (the reference never reverses)."""
    s_star = desired_gap(speed, speed - leaders.speed, idm.min_gap, idm.time_headway, idm.max_acceleration,
                         idm.comfortable_deceleration, floor_dynamic_part=False)
    gap = np.maximum(leaders.progress - progress - leaders.rear_length, idm.min_gap)
    accel = idm_acceleration(speed, np.maximum(target, MIN_IDM_TARGET_MPS), gap, s_star, idm.max_acceleration,
                             idm.exponent)
    accel = np.clip(accel, -idm.comfortable_deceleration, idm.max_acceleration)
    return progress + dt * speed, np.maximum(0.0, speed + dt * accel)


def _agents_at(forecast: Forecast, t: int, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The agents `rows`' most probable mode at forecast step t (0: now): centres [m, 2], boxes [m, 4, 2],
    headings and speeds [m]."""
    top = np.argmax(forecast.probs[rows], axis=1)
    k = max(t - 1, 0)
    xy = forecast.now[rows] if t == 0 else forecast.traj[rows, top, k]
    heading = forecast.heading[rows, top, k]
    speed = np.linalg.norm(forecast.velocity[rows, top, k], axis=-1)
    return xy, box_corners(xy, heading, forecast.size[rows, 0], forecast.size[rows, 1]), heading, speed


def _near_corridors(line: CentreLine, forecast: Forecast, steps: int, s_window: tuple[float, float],
                    reach_m: float) -> np.ndarray:
    """[M, steps + 1] bool: the agents whose most probable centre at each step (0: now) lies within
    the arc lengths `s_window` of the centre line and within `reach_m` of it sideways (so their box
    may touch some path's corridor)."""
    M = forecast.num_agents
    if M == 0:
        return np.zeros((0, steps + 1), bool)
    top = np.argmax(forecast.probs, axis=1)
    xy = np.concatenate([forecast.now[:, None], forecast.traj[np.arange(M), top, :steps]], axis=1)
    s, lateral = line.project(xy, s_window)
    return (np.abs(lateral) <= reach_m) & (s >= s_window[0]) & (s <= s_window[1])


def _poses(paths: list[CentreLine], rows_of: list[np.ndarray], progress: np.ndarray) -> np.ndarray:
    """The path poses [P, ..., 3] (x, y, heading) at each proposal's progress [P, ...] along its path."""
    out = np.empty(progress.shape + (3,))
    for path, rows in zip(paths, rows_of):
        out[rows, ..., :2] = path.at(progress[rows], np.zeros(progress[rows].shape))
        out[rows, ..., 2] = path.heading_at(progress[rows])
    return out


def idm_references(paths: list[CentreLine], offsets: np.ndarray, rear_xy: np.ndarray, rear_speed: float,
                   forecast: Forecast, config: PdmConfig, ego_size: tuple[float, float], dt: float, wheelbase: float,
                   target: np.ndarray) -> np.ndarray:
    """The reference rear-axle poses [P, H + 1, 3] of every (path, target speed [n]) proposal; paths[0]
    is the centre line, the others shifted from it by `offsets`."""
    H, idm, n = config.horizon_steps, config.idm, len(target)
    P = len(paths) * n
    path_of = np.repeat(np.arange(len(paths)), n)
    start = np.array([float(p.project(rear_xy[None])[0][0]) for p in paths])
    progress, speed = start[path_of].copy(), np.full(P, rear_speed)
    leaders = _Leaders(np.zeros(P), np.zeros(P), np.zeros(P))
    reach = float(np.max(target)) * idm.corridor_steps * dt
    sideways = float(np.max(np.abs(offsets))) + 0.5 * ego_size[1] + 0.5 * float(np.hypot(*forecast.size.max(0))) \
        if forecast.num_agents else 0.0
    near = _near_corridors(paths[0], forecast, H, (start[0] - CORRIDOR_MARGIN_M, start[0] + reach + CORRIDOR_MARGIN_M),
                           sideways + CORRIDOR_MARGIN_M)
    rows_of = [np.flatnonzero(path_of == i) for i in range(len(paths))]
    track = np.empty((P, H + 1))  # each proposal's progress along its path
    corridors = [(start[i], start[i] + reach) for i in range(len(paths))]
    updates = [t for t in range(H) if t == 0 or (t + 1) % idm.leader_update_steps == 0]
    agents = dict(zip(updates, _step_agents(paths, corridors, 0.5 * ego_size[1],
                                            [_agents_at(forecast, t + 1, np.flatnonzero(near[:, t + 1]))
                                             for t in updates])))
    for t in range(H):
        track[:, t] = progress
        if t in agents:
            _leaders(paths, path_of, rows_of, progress, agents[t], ego_size, wheelbase, leaders)
        progress, speed = idm_step(progress, speed, leaders, np.tile(target, len(paths)), idm, dt)
    track[:, H] = progress
    poses = _poses(paths, rows_of, track)
    return poses


def simulate_proposals(state0: np.ndarray, previous_control: np.ndarray, line: CentreLine, forecast: Forecast,
                       config: PdmConfig, ego_size: tuple[float, float], max_steering: float, dt: float,
                       wheelbase: float = HIGHWAY_ENV_WHEELBASE) -> Proposals:
    """Every (offset, target speed) proposal over `config.horizon_steps` steps (see the module docstring):
    the ego's centre state0 [4], the (acceleration, steering angle) it applied last step [2]."""
    H = config.horizon_steps
    paths = [line.shifted(o) for o in config.lateral_offsets]
    n = len(config.speed_fractions)
    rear0 = rear_axle_from_centre(state0, previous_control[0], previous_control[1], wheelbase)
    s0, _ = line.project(rear0[None, :2])
    limit = float(line.limit_at(s0)[0])
    limit = limit if np.isfinite(limit) and limit > 0 else config.idm.fallback_target_speed
    target = np.asarray(config.speed_fractions, np.float64) * limit
    reference = idm_references(paths, np.asarray(config.lateral_offsets, np.float64), rear0[:2], float(rear0[3]), forecast, config, ego_size, dt, wheelbase, target)
    tracker = LqrTracker(reference, dt, wheelbase, config.tracker)
    bicycle = np.empty(reference.shape[:2] + (LAGGED_STATE_DIM,))
    bicycle[:, 0] = rear0
    for t in range(H):
        accel, rate = tracker.command(t, bicycle[:, t])
        bicycle[:, t + 1] = lagged_bicycle_step(bicycle[:, t], accel, rate, dt, wheelbase, max_steering,
                                                config.accel_time_constant_s, config.steering_time_constant_s)
    states = centre_from_rear_axle(bicycle, wheelbase)
    arclength, _ = line.project(states[..., :2])
    P = len(reference)
    return Proposals(states=states, bicycle=bicycle, controls=bicycle[:, 1:, 4:6].copy(), reference=reference,
                     offsets=np.repeat(np.asarray(config.lateral_offsets, np.float64), n),
                     target_speeds=np.tile(target, len(paths)), path=np.repeat(np.arange(len(paths)), n),
                     arclength=arclength.reshape(P, H + 1))
