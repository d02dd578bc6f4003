"""PDM-Closed's emergency brake (tuplan_garage's PDMEmergencyBrake): when the best proposal meets an
at-fault collision within `time_to_infraction_s` and the ego is no faster than `max_ego_speed`,
the ego follows a braking reference instead.

The reference is a straight line along the ego's heading travelled at a speed from a velocity
controller towards 0: above `slow_speed`, error = clip(-gain v, min_accel, max_accel) and the
reference speed is reference_gain (v + error); at or below it, clip(slow P (0 - v) + slow D (-a),
min_accel, max_accel). As published, it is tracked like any proposal (nuPlan's LQR tracker and
lagged bicycle), so the ego brakes as hard as the tracker asks within the actuator lag.
"""
from __future__ import annotations

import numpy as np

from motion.bicycle import lagged_bicycle_step
from motion.lqr_tracker import LqrTracker
from sim.loop.policies.pdm_closed.config import EmergencyBrakeParameters, PdmConfig
from sim.loop.policies.pdm_closed.scorer import Scores


def needs_emergency_brake(scores: Scores, best: int, ego_speed: float, params: EmergencyBrakeParameters,
                          dt: float) -> bool:
    """Whether the best proposal's time to an at-fault collision is within the threshold, the ego slow enough."""
    return bool(scores.collision_step[best] * dt <= params.time_to_infraction_s and ego_speed <= params.max_ego_speed)


def brake_reference_speed(speed: float, accel: float, params: EmergencyBrakeParameters) -> float:
    """The braking reference's speed [m/s] from the ego's speed [m/s] and acceleration [m/s^2]."""
    if speed > params.slow_speed:
        error = float(np.clip(-params.gain * speed, params.min_accel, params.max_accel))
        return params.reference_gain * (speed + error)
    kp, kd = params.slow_gains
    return float(np.clip(kp * (0.0 - speed) + kd * (-accel), params.min_accel, params.max_accel))


def brake_states(rear0: np.ndarray, config: PdmConfig, dt: float, wheelbase: float, max_steering: float) -> np.ndarray:
    """The lagged bicycle's states [H + 1, 6] following the braking reference from rear0 [6]."""
    H = config.horizon_steps
    speed = brake_reference_speed(float(rear0[3]), float(rear0[4]), config.emergency_brake)
    t = np.arange(H + 1) * dt
    direction = np.array([np.cos(rear0[2]), np.sin(rear0[2])])
    poses = np.concatenate([rear0[:2] + (speed * t)[:, None] * direction, np.full((H + 1, 1), rear0[2])], axis=1)
    tracker = LqrTracker(poses[None], dt, wheelbase, config.tracker)
    states = np.empty((1, H + 1, 6))
    states[:, 0] = rear0
    for k in range(H):
        accel, rate = tracker.command(k, states[:, k])
        states[:, k + 1] = lagged_bicycle_step(states[:, k], accel, rate, dt, wheelbase, max_steering,
                                               config.accel_time_constant_s, config.steering_time_constant_s)
    return states[0]
