"""highway-env's kinematic bicycle (notes/highway-env.md, "Ego control"), in numpy and CasADi.

State x = (x, y, psi, v) with the reference point at the vehicle's centre, control
u = (a, delta) with delta the front-wheel angle. One explicit Euler step of dt:
    beta = atan(0.5 tan(delta))                 (slip angle at the centre)
    x   += v cos(psi + beta) dt
    y   += v sin(psi + beta) dt
    psi += v sin(beta) / (L / 2) dt
    v   <- max(0, v + a dt)
with the position and heading updates using the old psi and v, exactly as
highway_env.vehicle.kinematics.Vehicle.step does, and the speed held at 0 instead of going
below it, as our scenes clamp every vehicle (sim/scene/env.py: no reversing).

`rollout_symbolic`, the solver's model, leaves out the clamp (its kink at v = 0 would stall
Gauss-Newton steps); the planner keeps v >= 0 through its stiff nonnegative-speed residual
instead, so the two models agree on every plan the planner accepts.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

STATE_DIM = 4  #: x, y, psi, v
CONTROL_DIM = 2  #: a, delta


def slip_angle(delta):
    """beta = atan(0.5 tan(delta)) for numpy arrays or CasADi expressions."""
    if isinstance(delta, (ca.SX, ca.MX, ca.DM)):
        return ca.atan(0.5 * ca.tan(delta))
    return np.arctan(0.5 * np.tan(delta))


def rollout(state0: np.ndarray, controls: np.ndarray, step_s: float, wheelbase: float) -> np.ndarray:
    """States after each step, numpy.

    state0: [4]; controls: [T, 2] (a, delta) -> [T, 4] (x, y, psi, v) after steps 1..T.
    """
    state0 = np.asarray(state0, dtype=float)
    controls = np.asarray(controls, dtype=float)
    x, y, psi, v = state0.tolist()
    out = np.empty((controls.shape[0], STATE_DIM))
    half = 0.5 * wheelbase
    # The slip angles [T] and their sines at once: a ufunc gives each element what it gives the scalar.
    beta = np.arctan(0.5 * np.tan(controls[:, 1]))
    sin_beta = np.sin(beta)
    for t, (a, b, sin_b) in enumerate(zip(controls[:, 0].tolist(), beta.tolist(), sin_beta.tolist())):
        x, y, psi, v = (
            x + v * float(np.cos(psi + b)) * step_s,
            y + v * float(np.sin(psi + b)) * step_s,
            psi + v * sin_b / half * step_s,
            max(0.0, v + a * step_s),
        )
        out[t] = (x, y, psi, v)
    return out


def rollout_symbolic(state0, controls, step_s: float, wheelbase: float) -> list:
    """The same rollout on CasADi expressions.

    state0: [4] expression; controls: [T, 2] expression (row t = (a_t, delta_t)).
    Returns T states, each a [4] column expression.
    """
    x, y, psi, v = (state0[i] for i in range(STATE_DIM))
    half = 0.5 * wheelbase
    states = []
    for t in range(controls.shape[0]):
        a, delta = controls[t, 0], controls[t, 1]
        beta = ca.atan(0.5 * ca.tan(delta))
        x, y, psi, v = (
            x + v * ca.cos(psi + beta) * step_s,
            y + v * ca.sin(psi + beta) * step_s,
            psi + v * ca.sin(beta) / half * step_s,
            v + a * step_s,
        )
        states.append(ca.vertcat(x, y, psi, v))
    return states
