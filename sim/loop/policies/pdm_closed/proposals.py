"""PDM-Closed's proposals (tuplan_garage's PDMGenerator and PDMSimulator): the centre line shifted
by each of `PdmConfig.lateral_offsets`, times an IDM target speed of each of
`PdmConfig.speed_fractions` of the line's speed limit, each simulated `horizon_steps` steps with
highway-env's kinematic bicycle (motion/bicycle.py, vectorised over proposals): pure pursuit on the
shifted line for the steering, IDM (motion/idm.py) for the acceleration, its leader the nearest
forecast ahead within the ego's corridor along the line.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.angles import unit_circle_angle
from motion.bicycle import bicycle_step, slip_angle
from motion.idm import desired_gap, idm_acceleration
from planner.config import HIGHWAY_ENV_WHEELBASE
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.config import IdmParameters, PdmConfig, TrackerParameters
from sim.loop.policies.pdm_closed.forecast import Forecast

#: Searching a proposal's projection this far around its last arc length [m] (40 m/s x 0.1 s = 4 m).
PROJECTION_REACH_M = 10.0
#: The pursuit goal is taken at least this far away [m] (curvature's denominator).
MIN_GOAL_DISTANCE_M = 1e-3
#: IDM's gap and desired speed are floored at these (no division by 0) [m], [m/s].
MIN_IDM_GAP_M = 1e-2
MIN_IDM_TARGET_MPS = 1e-3


@dataclass
class Proposals:
    """Simulated proposals: states [P, H + 1, 4] (the current state first), controls [P, H, 2],
    offsets and target speeds [P], arc length along the centre line [P, H + 1]."""

    states: np.ndarray
    controls: np.ndarray
    offsets: np.ndarray
    target_speeds: np.ndarray
    arclength: np.ndarray


@dataclass
class LeaderTracks:
    """The leaders' most probable modes along the centre line, per forecast step (the current
    one first): arc length, signed lateral offset and speed along the line [M, H + 1], lengths
    and half widths [M]."""

    s: np.ndarray
    lateral: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    half_width: np.ndarray

    @classmethod
    def along(cls, line: CentreLine, leaders: Forecast, horizon: int, step_s: float) -> "LeaderTracks":
        M = leaders.num_agents
        top = np.argmax(leaders.probs, axis=1)
        lead_xy = np.concatenate([leaders.now[:, None], leaders.traj[np.arange(M), top]], axis=1)  # [M, H + 1, 2]
        lead_s, lead_l = line.project(lead_xy) if M else (np.zeros((0, horizon + 1)), np.zeros((0, horizon + 1)))
        lead_v = np.gradient(lead_s, step_s, axis=1) if M else lead_s
        return cls(s=lead_s, lateral=lead_l, speed=lead_v, length=leaders.size[:, 0], half_width=0.5 * leaders.size[:, 1])


def pure_pursuit_steering(line: CentreLine, x: np.ndarray, s: np.ndarray, offsets: np.ndarray,
                          slip_prev: np.ndarray, tracker: TrackerParameters, wheelbase: float,
                          steering_range: tuple[float, float]) -> np.ndarray:
    """Front-wheel angles [P] steering states x [P, 4] at arc lengths s [P] towards their lines
    shifted by `offsets` [P] (centre reference point: the heading plus last step's slip angle)."""
    v = np.maximum(x[:, 3], 0.0)
    lookahead = np.maximum(tracker.min_lookahead_m, tracker.lookahead_time_s * v)
    goal = line.at(s + lookahead, offsets)
    alpha = np.arctan2(goal[:, 1] - x[:, 1], goal[:, 0] - x[:, 0]) - (x[:, 2] + slip_prev)
    alpha = unit_circle_angle(alpha)
    curvature = 2.0 * np.sin(alpha) / np.linalg.norm(goal - x[:, :2], axis=1).clip(MIN_GOAL_DISTANCE_M)
    beta = np.arcsin(np.clip(curvature * 0.5 * wheelbase, -1.0, 1.0))
    return np.clip(np.arctan(2.0 * np.tan(beta)), *steering_range)


def leader_gap(tracks: LeaderTracks, t: int, s: np.ndarray, lateral: np.ndarray, v: np.ndarray,
               ego_size: tuple[float, float], corridor_margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(bumper-to-bumper gap [P] to the nearest leader ahead in each proposal's corridor at step t,
    inf for none; approach rate [P], 0 for none) of proposals at arc length s, lateral offset and speed v [P]."""
    P = len(s)
    if len(tracks.s) == 0:
        return np.full(P, np.inf), np.zeros(P)
    length, width = ego_size
    ahead = tracks.s[None, :, t] > s[:, None]  # [P, M]
    corridor = np.abs(tracks.lateral[None, :, t] - lateral[:, None]) < 0.5 * width + tracks.half_width[None] \
        + corridor_margin
    g = tracks.s[None, :, t] - s[:, None] - 0.5 * (length + tracks.length[None])
    g = np.where(ahead & corridor, g, np.inf)
    j = np.argmin(g, axis=1)
    gap = g[np.arange(P), j]
    return gap, np.where(np.isfinite(gap), v - tracks.speed[j, t], 0.0)


def proposal_acceleration(v: np.ndarray, gap: np.ndarray, approach_rate: np.ndarray, target: np.ndarray,
                          idm: IdmParameters, acceleration_range: tuple[float, float], step_s: float) -> np.ndarray:
    """IDM's acceleration [P] within the bounds, never reversing (speed v, gap, approach rate, target [P])."""
    s_star = desired_gap(v, approach_rate, idm.min_gap, idm.time_headway, idm.max_acceleration,
                         idm.comfortable_deceleration)
    accel = idm_acceleration(v, np.maximum(target, MIN_IDM_TARGET_MPS), np.maximum(gap, MIN_IDM_GAP_M), s_star,
                             idm.max_acceleration, idm.exponent)
    accel = np.clip(accel, *acceleration_range)
    return np.maximum(accel, -v / step_s)  # stop at v = 0, never reverse


def simulate_proposals(state0: np.ndarray, line: CentreLine, leaders: Forecast, config: PdmConfig,
                       ego_size: tuple[float, float], steering_range: tuple[float, float],
                       step_s: float, wheelbase: float = HIGHWAY_ENV_WHEELBASE) -> Proposals:
    """Every (offset, target speed) proposal simulated `config.horizon_steps` steps (see the module docstring).

    `leaders`: the forecasts IDM follows (constant velocity in PDM-Closed), their most probable mode.
    """
    H = config.horizon_steps
    offsets = np.repeat(np.asarray(config.lateral_offsets, np.float64), len(config.speed_fractions))
    fractions = np.tile(np.asarray(config.speed_fractions, np.float64), len(config.lateral_offsets))
    P = len(offsets)
    s0, _ = line.project(state0[None, :2])
    target = fractions * float(line.limit_at(s0)[0])
    tracks = LeaderTracks.along(line, leaders, H, step_s)
    states = np.empty((P, H + 1, 4))
    controls = np.empty((P, H, 2))
    arclength = np.empty((P, H + 1))
    states[:, 0] = state0
    x = np.repeat(state0[None], P, axis=0)
    slip = np.zeros(P)
    s_prev = np.full(P, float(s0[0]))
    for t in range(H):
        # A step moves at most v dt (< PROJECTION_REACH_M at highway-env's top speed) along the line.
        s, lateral = line.project(x[:, :2], (s_prev.min() - PROJECTION_REACH_M, s_prev.max() + PROJECTION_REACH_M))
        s_prev = s
        arclength[:, t] = s
        v = np.maximum(x[:, 3], 0.0)
        steer = pure_pursuit_steering(line, x, s, offsets, slip, config.tracker, wheelbase, steering_range)
        slip = slip_angle(steer)
        gap, approach_rate = leader_gap(tracks, t, s, lateral, v, ego_size, config.idm.corridor_margin)
        accel = proposal_acceleration(v, gap, approach_rate, target, config.idm, config.acceleration_range, step_s)
        controls[:, t] = np.stack([accel, steer], axis=1)
        x = bicycle_step(x, accel, steer, step_s, wheelbase)
        states[:, t + 1] = x
    arclength[:, H] = line.project(x[:, :2], (s_prev.min() - PROJECTION_REACH_M,
                                              s_prev.max() + PROJECTION_REACH_M))[0]
    return Proposals(states=states, controls=controls, offsets=offsets, target_speeds=target, arclength=arclength)
