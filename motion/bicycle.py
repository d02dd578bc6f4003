"""highway-env's kinematic bicycle (highway_env.vehicle.kinematics.Vehicle.step), one explicit Euler step.

State (x, y, psi, v) with the reference point at the vehicle's centre, control (a, delta) with
delta the front-wheel angle and L the wheelbase (highway-env: the vehicle's length):
    beta = atan(0.5 tan(delta))                 (slip angle at the centre)
    x   += v cos(psi + beta) dt
    y   += v sin(psi + beta) dt
    psi += v sin(beta) / (L / 2) dt
    v   += a dt
the position and heading updates using the old psi and v, exactly as highway-env does.
`bicycle_step` holds the speed at 0 instead of letting it go below, as the scenes clamp every
vehicle (no reversing); `euler_update` is the unclamped update of one state, written once for
numpy, for Python floats (pass math.cos / math.sin) and for CasADi expressions (ca.cos / ca.sin),
so every model of the bicycle in the project evaluates the same expression.

nuPlan's kinematic bicycle with actuator lags (nuplan-devkit's KinematicBicycleModel, which
tuplan_garage's PDM-Closed simulates its proposals with) is `lagged_bicycle_step`: the reference
point at the rear axle, psi' = v tan(delta) / L, and the commanded acceleration and steering
angle reaching the vehicle through first-order lags. In continuous time it is highway-env's
bicycle seen from the rear axle, L / 2 behind the centre (`centre_from_rear_axle`).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

STATE_DIM = 4  #: x, y, psi, v
CONTROL_DIM = 2  #: a, delta
#: highway-env's kinematic Vehicle: LENGTH 5 m, the wheelbase its length, the reference point at the centre.
HIGHWAY_ENV_WHEELBASE = 5.0  # [m]
#: nuPlan's kinematic bicycle: first-order time constants of the acceleration and steering angle [s].
ACCEL_TIME_CONSTANT_S = 0.2
STEERING_TIME_CONSTANT_S = 0.05
#: The lagged bicycle's state: rear-axle x, y, heading, rear-axle speed, applied acceleration and steering angle.
LAGGED_STATE_DIM = 6


def slip_angle(steer, atan: Callable = np.arctan, tan: Callable = np.tan):
    """beta = atan(0.5 tan(delta)) of front-wheel angles `steer` (numpy by default; pass math or
    CasADi functions for floats or expressions)."""
    return atan(0.5 * tan(steer))


def steering_angle(slip, atan: Callable = np.arctan, tan: Callable = np.tan):
    """delta = atan(2 tan(beta)): the front-wheel angle that gives slip angle(s) `slip` (the inverse
    of `slip_angle`)."""
    return atan(2.0 * tan(slip))


def euler_update(x, y, psi, v, accel, slip, dt: float, wheelbase: float,
                 cos: Callable = np.cos, sin: Callable = np.sin) -> tuple:
    """(x, y, psi, v) after one explicit Euler step of dt with acceleration `accel` and slip angle
    `slip` (`slip_angle` of the steering), speed not clamped; arguments broadcast together."""
    return (x + v * cos(psi + slip) * dt,
            y + v * sin(psi + slip) * dt,
            psi + v * sin(slip) / (0.5 * wheelbase) * dt,
            v + accel * dt)


def bicycle_step(state: np.ndarray, accel: np.ndarray, steer: np.ndarray, dt: float, wheelbase: float) -> np.ndarray:
    """One step of states [..., 4] (x, y, psi, v) under accelerations and steering angles [...] -> [..., 4];
    the speed held at 0 (no reversing)."""
    state = np.asarray(state, np.float64)
    x, y, psi, v = np.moveaxis(state, -1, 0)
    x, y, psi, v = euler_update(x, y, psi, v, accel, slip_angle(steer), dt, wheelbase)
    return np.stack([x, y, psi, np.maximum(0.0, v)], axis=-1)


def bicycle_rollout(state0: np.ndarray, controls: np.ndarray, dt: float, wheelbase: float) -> np.ndarray:
    """States after each step from state0 [4] under controls [T, 2] (a, delta) -> [T, 4] after steps 1..T,
    the speed held at 0. A loop over Python floats: a plan of 30 steps is rolled out in microseconds."""
    controls = np.asarray(controls, dtype=np.float64)
    x, y, psi, v = np.asarray(state0, dtype=np.float64).tolist()
    out = np.empty((controls.shape[0], STATE_DIM))
    # The slip angles [T] at once: a ufunc gives each element what it gives the scalar.
    slips = slip_angle(controls[:, 1]).tolist()
    for t, (a, b) in enumerate(zip(controls[:, 0].tolist(), slips)):
        x, y, psi, v = euler_update(x, y, psi, v, a, b, dt, wheelbase, cos=math.cos, sin=math.sin)
        v = max(0.0, v)
        out[t] = (x, y, psi, v)
    return out


def lag_filter(current: np.ndarray, commanded: np.ndarray, dt: float, time_constant: float) -> np.ndarray:
    """One step of a first-order lag (nuPlan's discretisation): current + dt / (dt + tau) (commanded - current)."""
    return current + dt / (dt + time_constant) * (commanded - current)


def lagged_bicycle_step(state: np.ndarray, accel_cmd: np.ndarray, steering_rate_cmd: np.ndarray, dt: float,
                        wheelbase: float, max_steering: float,
                        accel_time_constant: float = ACCEL_TIME_CONSTANT_S,
                        steering_time_constant: float = STEERING_TIME_CONSTANT_S) -> np.ndarray:
    """nuPlan's kinematic bicycle, one step: states [..., 6] (rear-axle x, y, psi, v, applied acceleration,
    steering angle) under commanded accelerations and steering rates [...] -> [..., 6].

    The commands pass through the lags first: the acceleration towards its command, the steering
    angle towards (steering angle + dt x commanded rate). Position and heading then move with the
    old speed, heading and steering angle, the speed with the new acceleration, and the steering
    angle takes its new value clipped to +-max_steering (the integration order of nuPlan's model).
    The speed is held at 0 (no reversing), as the scenes hold every vehicle.
    """
    state = np.asarray(state, np.float64)
    x, y, psi, v, accel, steer = np.moveaxis(state, -1, 0)
    new_accel = lag_filter(accel, accel_cmd, dt, accel_time_constant)
    new_steer = lag_filter(steer, steer + dt * np.asarray(steering_rate_cmd), dt, steering_time_constant)
    out = np.stack([x + v * np.cos(psi) * dt, y + v * np.sin(psi) * dt,
                    psi + v * np.tan(steer) / wheelbase * dt, np.maximum(0.0, v + new_accel * dt),
                    new_accel, np.clip(new_steer, -max_steering, max_steering)], axis=-1)
    return out


def centre_from_rear_axle(state: np.ndarray, wheelbase: float) -> np.ndarray:
    """highway-env's centre states [..., 4] (x, y, psi, v) of lagged-bicycle states [..., 6]: the centre
    half a wheelbase ahead of the rear axle, its speed v / cos(beta) (beta the slip angle at the centre)."""
    x, y, psi, v = np.moveaxis(np.asarray(state, np.float64)[..., :4], -1, 0)
    beta = slip_angle(np.asarray(state)[..., 5])
    half = 0.5 * wheelbase
    return np.stack([x + half * np.cos(psi), y + half * np.sin(psi), psi, v / np.cos(beta)], axis=-1)


def rear_axle_from_centre(state: np.ndarray, accel: np.ndarray, steer: np.ndarray, wheelbase: float) -> np.ndarray:
    """The lagged-bicycle states [..., 6] of highway-env centre states [..., 4] (x, y, psi, v) applying
    accelerations and steering angles [...] (the inverse of `centre_from_rear_axle`)."""
    x, y, psi, v = np.moveaxis(np.asarray(state, np.float64), -1, 0)
    steer = np.asarray(steer, np.float64)
    half = 0.5 * wheelbase
    return np.stack(np.broadcast_arrays(x - half * np.cos(psi), y - half * np.sin(psi), psi,
                                        v * np.cos(slip_angle(steer)), np.asarray(accel, np.float64), steer), axis=-1)
