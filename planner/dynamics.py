"""The planner's vehicle model: highway-env's kinematic bicycle (motion.bicycle), in numpy and CasADi.

State x = (x, y, psi, v), control u = (a, delta) with delta the front-wheel angle; one explicit
Euler step per dt, the update of highway_env.vehicle.kinematics.Vehicle.step (motion.bicycle).

`rollout` (numpy) holds the speed at 0 instead of going below it, as our scenes clamp every
vehicle (sim/scene/env.py: no reversing). `rollout_symbolic`, the solver's model, evaluates the
same update on CasADi expressions but leaves out the clamp (its kink at v = 0 would stall
Gauss-Newton steps); the planner keeps v >= 0 through its stiff nonnegative-speed residual
instead, so the two models agree on every plan the planner accepts.
"""
from __future__ import annotations

import casadi as ca

from motion.bicycle import CONTROL_DIM, STATE_DIM, euler_update, slip_angle
from motion.bicycle import bicycle_rollout as rollout

__all__ = ["CONTROL_DIM", "STATE_DIM", "rollout", "rollout_symbolic"]


def rollout_symbolic(state0, controls, step_s: float, wheelbase: float) -> list:
    """The rollout on CasADi expressions, speed not clamped.

    state0: [4] expression; controls: [T, 2] expression (row t = (a_t, delta_t)).
    Returns T states, each a [4] column expression.
    """
    x, y, psi, v = (state0[i] for i in range(STATE_DIM))
    states = []
    for t in range(controls.shape[0]):
        beta = slip_angle(controls[t, 1], atan=ca.atan, tan=ca.tan)
        x, y, psi, v = euler_update(x, y, psi, v, controls[t, 0], beta, step_s, wheelbase, cos=ca.cos, sin=ca.sin)
        states.append(ca.vertcat(x, y, psi, v))
    return states
