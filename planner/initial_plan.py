"""Initial plans: inverse kinematics of a predicted ego trajectory, constant velocity, car following,
braking in lane (also the emergency stop, at its own deceleration).

Plans along the centre line (car following, braking) steer with a lane-keeping law in yaw rate
(`along_line`): the curvature's yaw rate plus a correction of the velocity direction towards
the line's, the lateral offset closed over 1 / LATERAL_GAIN, the yaw acceleration bounded.

Inverse kinematics (paper Sec. 4.6: the ego's top-mode prediction "converted into control
sequences"): smooth the predicted points with a Whittaker smoother (plain differencing of
5 cm noise saturates the controls), then track them step by step through the exact bicycle
(motion.bicycle): the steering makes the velocity direction psi + beta
point at the next point, the acceleration makes the next speed the one the points need.
Where the points barely move (standing still) the heading is held: delta = 0.
"""
from __future__ import annotations

import math

import numpy as np

from motion.angles import wrap_angle
from motion.bicycle import CONTROL_DIM, euler_update, slip_angle, steering_angle
from motion.idm import IDM_EXPONENT, desired_gap, idm_acceleration

#: Whittaker smoother penalty on second differences (about 20 smooths 5 cm noise without lag).
WHITTAKER_LAMBDA = 20.0
#: Relative weight keeping the smoothed path through the ego's current position.
ANCHOR_WEIGHT = 1e4
#: Below this displacement per step [m] (0.1 m/s at 10 Hz) the heading is held.
STANDSTILL_DISPLACEMENT = 0.01
#: IDM's gaps [m] beyond which no leader counts / below which the gap is floored (a finite
#: interaction term).
IDM_NO_LEADER_GAP = 1.0e3
IDM_MIN_GAP = 0.1
#: Desired speed floor [m/s] (a speed limit of 0 would divide by zero).
IDM_MIN_DESIRED_SPEED = 0.1
#: Lane keeping (`along_line`): the velocity direction is steered towards the line's direction
#: minus atan(LATERAL_GAIN * offset / max(v, MIN_TRACKING_SPEED)) (Stanley's law: the offset decays
#: at about LATERAL_GAIN [1/s]), with the yaw rate that closes the direction error in
#: DIRECTION_TIME [s], no faster than a stop at the yaw-acceleration bound allows.
LATERAL_GAIN = 1.0
MIN_TRACKING_SPEED = 3.0
DIRECTION_TIME = 0.3
#: ... and over at least DIRECTION_DISTANCE [m] travelled (at low speed a heading error closed within
#: DIRECTION_TIME needs full steering).
DIRECTION_DISTANCE = 3.0
#: Half the arc length [m] over which the line's direction (and its curvature) is taken.
DIRECTION_STEP = 1.0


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
    max_beta = slip_angle(max(abs(lower[1]), abs(upper[1])), math.atan, math.tan)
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
        delta = min(max(steering_angle(beta, math.atan, math.tan), lower[1]), upper[1])
        a = min(max((next_speed - v) / step_s, lower[0]), upper[0])
        a = no_reverse_acceleration(a, v, step_s, upper[0])
        controls[t] = (a, delta)
        beta = slip_angle(delta, math.atan, math.tan)
        prev_x, prev_y = tx[t], ty[t]
        x, y, psi, v = euler_update(x, y, psi, v, a, beta, step_s, wheelbase, math.cos, math.sin)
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


def no_reverse_acceleration(a: float, v: float, step_s: float, upper: float) -> float:
    """a raised where it would take the speed v below zero within the step, inside the bound `upper`:
    from a negative speed this accelerates towards rest (at most `upper`), never beyond the bounds."""
    return min(max(a, min(-v / step_s, upper)), upper)


def along_line(state0: np.ndarray, line_points: np.ndarray, line_arclength: np.ndarray, start_arclength: float,
               accelerations: np.ndarray, step_s: float, wheelbase: float,
               lower: tuple[float, float], upper: tuple[float, float],
               max_yaw_acceleration: float | None = None, previous_steering: float | None = None) -> np.ndarray:
    """Controls [T, 2]: the given accelerations [T] (inside the bounds, never reversing), steering along
    the centre line (line_points [P, 2], line_arclength [P]; start_arclength the ego's projection).

    Per step, with theta(s) the line's direction and k its curvature, the yaw rate
        r* = v k - sign(e) min(|e| / max(DIRECTION_TIME, DIRECTION_DISTANCE / v), sqrt(2 r'_max |e|)),
        e = wrap(psi + beta_k - theta + atan(LATERAL_GAIN l / max(v, MIN_TRACKING_SPEED))),
    with l the lateral offset (left > 0) and beta_k = asin(k L / 2) the slip that points the velocity
    along the curve. With max_yaw_acceleration r'_max [rad/s^2], r* moves by at most r'_max dt per
    step, from the yaw rate of previous_steering (the steering applied last step) where given.
    """
    x, y, psi, v = (float(c) for c in state0)
    s = float(start_arclength)
    half = 0.5 * wheelbase
    max_sin_beta = math.sin(slip_angle(max(abs(lower[1]), abs(upper[1])), math.atan, math.tan))
    beta = 0.0 if previous_steering is None else slip_angle(previous_steering, math.atan, math.tan)
    yaw_rate = None if previous_steering is None else v * math.sin(beta) / half
    xs, ys = line_points[:, 0], line_points[:, 1]

    controls = np.zeros((len(accelerations), CONTROL_DIM))
    for t, a in enumerate(accelerations):
        # The line's points at s and at the ends of the three chords (of s, s + step, s - step) that
        # give its direction and curvature, in one interpolation (the chords smooth across vertices).
        ahead, behind = s + DIRECTION_STEP, s - DIRECTION_STEP
        at = [s, behind, ahead, ahead - DIRECTION_STEP, ahead + DIRECTION_STEP,
              behind - DIRECTION_STEP, behind + DIRECTION_STEP]
        qx, qy = np.interp(at, line_arclength, xs).tolist(), np.interp(at, line_arclength, ys).tolist()
        px, py = qx[0], qy[0]
        theta = math.atan2(qy[2] - qy[1], qx[2] - qx[1])
        offset = -math.sin(theta) * (x - px) + math.cos(theta) * (y - py)  # left of the line > 0
        theta_ahead = math.atan2(qy[4] - qy[3], qx[4] - qx[3])
        theta_behind = math.atan2(qy[6] - qy[5], qx[6] - qx[5])
        curvature = _wrap(theta_ahead - theta_behind) / (2.0 * DIRECTION_STEP)
        curve_rate = max(v, 0.0) * curvature  # the yaw rate that follows the curve
        # The heading that points the velocity along the line on this curve: theta - beta_k.
        curve_beta = math.asin(min(max(curvature * half, -max_sin_beta), max_sin_beta))
        error = _wrap(psi + curve_beta - theta + math.atan(LATERAL_GAIN * offset / max(v, MIN_TRACKING_SPEED)))
        correction = abs(error) / max(DIRECTION_TIME, DIRECTION_DISTANCE / max(v, 1e-3))
        if max_yaw_acceleration is not None:
            correction = min(correction, math.sqrt(2.0 * max_yaw_acceleration * abs(error)))
        wanted = curve_rate - math.copysign(correction, error)
        if max_yaw_acceleration is not None and yaw_rate is not None:
            wanted = min(max(wanted, yaw_rate - max_yaw_acceleration * step_s), yaw_rate + max_yaw_acceleration * step_s)
        if v * step_s < STANDSTILL_DISPLACEMENT:
            beta = 0.0
        else:
            beta = math.asin(min(max(wanted * half / v, -max_sin_beta), max_sin_beta))
        delta = min(max(steering_angle(beta, math.atan, math.tan), lower[1]), upper[1])
        beta = slip_angle(delta, math.atan, math.tan)
        controls[t] = (a, delta)
        yaw_rate = v * math.sin(beta) / half
        s += v * math.cos(psi + beta - theta) * step_s
        x, y, psi, v = euler_update(x, y, psi, v, a, beta, step_s, wheelbase, math.cos, math.sin)
    return controls


def stopping_accelerations(speed: float, steps: int, step_s: float, deceleration: float, upper: float,
                           start: float | None = None, max_jerk: float | None = None) -> np.ndarray:
    """[T] braking at `deceleration` (< 0) to rest, then 0; from a negative speed, towards rest at most `upper`.
    With `start` (the acceleration applied last step) and `max_jerk` [m/s^3], the braking builds up
    from `start` no faster than max_jerk allows (the hardest braking a jerk-bounded plan can do)."""
    out = np.zeros(steps)
    v = float(speed)
    a = None if start is None or max_jerk is None else float(start)
    for t in range(steps):
        target = deceleration if a is None else max(deceleration, a - max_jerk * step_s)
        out[t] = no_reverse_acceleration(target if v > 0 else 0.0, v, step_s, upper)
        a = None if a is None else out[t]
        v += out[t] * step_s
    return out


def braking_in_lane(state0: np.ndarray, line_points: np.ndarray, line_arclength: np.ndarray,
                    start_arclength: float, steps: int, step_s: float, wheelbase: float,
                    lower: tuple[float, float], upper: tuple[float, float],
                    deceleration: float | None = None, max_yaw_acceleration: float | None = None,
                    previous_steering: float | None = None, start_acceleration: float | None = None,
                    max_jerk: float | None = None) -> np.ndarray:
    """Controls [T, 2]: braking to a stop (never reversing) at `deceleration` (default lower[0]) while
    steering along the centre line (`along_line`). line_points [P, 2] and line_arclength [P] describe
    the centre line; start_arclength is the ego's projection on it. With start_acceleration (the one
    applied last step) and max_jerk [m/s^3] the braking ramps up from it at the jerk bound."""
    decel = lower[0] if deceleration is None else deceleration
    acc = stopping_accelerations(float(state0[3]), steps, step_s, decel, upper[0], start=start_acceleration,
                                 max_jerk=max_jerk)
    return along_line(state0, line_points, line_arclength, start_arclength, acc, step_s, wheelbase,
                      (min(lower[0], decel), lower[1]), upper, max_yaw_acceleration, previous_steering)


def idm_accelerations(speed0: float, start_arclength: float, limit: np.ndarray, speed: np.ndarray,
                      standstill_gap: float, time_gap: float, step_s: float,
                      lower: tuple[float, float], upper: tuple[float, float]) -> np.ndarray:
    """[T] accelerations of the Intelligent Driver Model behind `limit` [T], from speed0 at start_arclength.

    limit[t] is the arc length the ego's centre must stay behind at step t (conflicts.py; its
    rate of change is the "leader's" speed), speed [T] the desired speed. IDM (motion.idm, the
    2000 paper's desired gap, floored at 0): a = a_max (1 - (v / v0)^4 - (s* / s)^2),
    s* = max(0, s0 + v tau + v dv / (2 sqrt(a_max b))), with a_max = upper[0], b = -lower[0],
    clipped to the bounds, never reversing.
    """
    T = len(limit)
    a_max, b = upper[0], -lower[0]
    lead_speed = np.maximum(np.diff(np.concatenate([limit[:1], limit])) / step_s, 0.0)
    acc = np.zeros(T)
    v, s = float(speed0), start_arclength
    for t in range(T):
        v0 = max(float(speed[t]), IDM_MIN_DESIRED_SPEED)
        gap = limit[t] - s
        wanted = desired_gap(max(v, 0.0), v - lead_speed[t], standstill_gap, time_gap, a_max, b,
                             floor_dynamic_part=False)
        gap = max(gap, IDM_MIN_GAP) if gap < IDM_NO_LEADER_GAP else math.inf  # inf: no leader
        a = min(max(float(idm_acceleration(max(v, 0.0), v0, gap, wanted, a_max, IDM_EXPONENT)), lower[0]), upper[0])
        acc[t] = no_reverse_acceleration(a, v, step_s, upper[0])
        s += max(v, 0.0) * step_s
        v += acc[t] * step_s
    return acc


def car_following(state0: np.ndarray, line_points: np.ndarray, line_arclength: np.ndarray, start_arclength: float,
                  limit: np.ndarray, speed: np.ndarray, standstill_gap: float, time_gap: float, step_s: float,
                  wheelbase: float, lower: tuple[float, float], upper: tuple[float, float],
                  max_yaw_acceleration: float | None = None, previous_steering: float | None = None) -> np.ndarray:
    """Controls [T, 2]: `idm_accelerations` behind `limit`, steering along the centre line (`along_line`)."""
    acc = idm_accelerations(float(state0[3]), start_arclength, limit, speed, standstill_gap, time_gap, step_s,
                            lower, upper)
    return along_line(state0, line_points, line_arclength, start_arclength, acc, step_s, wheelbase, lower, upper,
                      max_yaw_acceleration, previous_steering)


def _wrap(angle: float) -> float:
    """motion.angles.wrap_angle of one float, as a float."""
    return float(wrap_angle(angle))
