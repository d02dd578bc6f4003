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
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

STATE_DIM = 4  #: x, y, psi, v
CONTROL_DIM = 2  #: a, delta
#: highway-env's kinematic Vehicle: LENGTH 5 m, the wheelbase its length, the reference point at the centre.
HIGHWAY_ENV_WHEELBASE = 5.0  # [m]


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
