"""Initial plans: inverse kinematics of a predicted ego trajectory, constant velocity, braking in lane.

Inverse kinematics (paper Sec. 4.6: the ego's top-mode prediction "converted into control
sequences"): smooth the predicted points with a Whittaker smoother (notes/planner.md: plain
differencing of 5 cm noise saturates the controls), then track them step by step through
the exact bicycle (dynamics.py): the steering makes the velocity direction psi + beta
point at the next point, the acceleration makes the next speed the one the points need.
Where the points barely move (standing still) the heading is held: delta = 0.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import CONTROL_DIM

#: Whittaker smoother penalty on second differences (notes/planner.md: about 20).
WHITTAKER_LAMBDA = 20.0
#: Relative weight keeping the smoothed path through the ego's current position.
ANCHOR_WEIGHT = 1e4
#: Below this displacement per step [m] (0.1 m/s at 10 Hz) the heading is held.
STANDSTILL_DISPLACEMENT = 0.01


def whittaker_smooth(points: np.ndarray, lam: float = WHITTAKER_LAMBDA,
                     weights: np.ndarray | None = None) -> np.ndarray:
    """Whittaker smoother: argmin_z sum w_i |z_i - p_i|^2 + lam sum |D^2 z|^2; points [N, 2]."""
    n = len(points)
    if n < 3:
        return points.copy()
    w = np.ones(n) if weights is None else weights
    D = np.diff(np.eye(n), n=2, axis=0)  # [N-2, N]
    system = np.diag(w) + lam * D.T @ D
    return np.linalg.solve(system, w[:, None] * points)


def track_points(state0: np.ndarray, targets: np.ndarray, step_s: float, wheelbase: float,
                 lower: tuple[float, float], upper: tuple[float, float]) -> np.ndarray:
    """Controls [T, 2] that drive the bicycle from state0 [4] through targets [T, 2] (after each step)."""
    x, y, psi, v = (float(c) for c in state0)
    tx, ty = (np.asarray(targets, dtype=float).T).tolist()  # plain floats: a scalar loop
    T = len(tx)
    controls = np.zeros((T, CONTROL_DIM))
    half = 0.5 * wheelbase
    max_beta = math.atan(0.5 * math.tan(max(abs(lower[1]), abs(upper[1]))))
    prev_x, prev_y = x, y
    for t in range(T):
        dx, dy = tx[t] - x, ty[t] - y
        dist = math.hypot(dx, dy)
        # Speed wanted during the next step: what the path needs from target t to t+1.
        if t + 1 < T:
            next_speed = math.hypot(tx[t + 1] - tx[t], ty[t + 1] - ty[t]) / step_s
        else:
            next_speed = math.hypot(tx[t] - prev_x, ty[t] - prev_y) / step_s
        if dist < STANDSTILL_DISPLACEMENT or v * step_s < STANDSTILL_DISPLACEMENT:
            beta = 0.0
        else:
            beta = min(max(_wrap(math.atan2(dy, dx) - psi), -max_beta), max_beta)
        delta = min(max(math.atan(2.0 * math.tan(beta)), lower[1]), upper[1])
        a = min(max((next_speed - v) / step_s, lower[0]), upper[0])
        if v + a * step_s < 0:  # never plan to reverse
            a = -v / step_s
        controls[t] = (a, delta)
        beta = math.atan(0.5 * math.tan(delta))
        prev_x, prev_y = tx[t], ty[t]
        x, y, psi, v = (x + v * math.cos(psi + beta) * step_s, y + v * math.sin(psi + beta) * step_s,
                        psi + v * math.sin(beta) / half * step_s, v + a * step_s)
    return controls


def inverse_kinematics(state0: np.ndarray, trajectory: np.ndarray, step_s: float, wheelbase: float,
                       lower: tuple[float, float], upper: tuple[float, float],
                       lam: float = WHITTAKER_LAMBDA) -> np.ndarray:
    """Controls [T, 2] reproducing a predicted trajectory [T, 2] (positions after steps 1..T)."""
    trajectory = np.asarray(trajectory, dtype=float)
    path = np.vstack([np.asarray(state0[:2], dtype=float), trajectory])
    weights = np.ones(len(path))
    weights[0] = ANCHOR_WEIGHT
    smooth = whittaker_smooth(path, lam, weights)
    return track_points(state0, smooth[1:], step_s, wheelbase, lower, upper)


def constant_velocity(state0: np.ndarray, steps: int, step_s: float) -> np.ndarray:
    """[T, 2] positions at constant speed along the current heading."""
    x, y, psi, v = np.asarray(state0, dtype=float)
    v = max(v, 0.0)
    t = step_s * np.arange(1, steps + 1)
    return np.stack([x + v * t * np.cos(psi), y + v * t * np.sin(psi)], axis=1)


def braking_in_lane(state0: np.ndarray, line_points: np.ndarray, line_arclength: np.ndarray,
                    start_arclength: float, steps: int, step_s: float, wheelbase: float,
                    lower: tuple[float, float], upper: tuple[float, float]) -> np.ndarray:
    """Controls [T, 2]: full braking to a stop (never reversing) while steering along the centre line.

    line_points [P, 2] and line_arclength [P] describe the centre line; start_arclength
    is the ego's projection on it.
    """
    v = max(float(state0[3]), 0.0)
    decel = -lower[0]
    speeds, s = [], start_arclength
    targets = np.zeros((steps, 2))
    for t in range(steps):
        s += v * step_s
        v = max(v - decel * step_s, 0.0)
        speeds.append(v)
        targets[t] = [np.interp(s, line_arclength, line_points[:, 0]),
                      np.interp(s, line_arclength, line_points[:, 1])]
    controls = track_points(state0, targets, step_s, wheelbase, lower, upper)
    # Acceleration: exactly the braking profile, clipped at standstill.
    v = max(float(state0[3]), 0.0)
    for t in range(steps):
        controls[t, 0] = max(-decel, -v / step_s) if v > 0 else 0.0
        v = max(v + controls[t, 0] * step_s, 0.0)
    return controls


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi
