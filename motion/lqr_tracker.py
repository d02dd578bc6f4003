"""nuPlan's LQR trajectory tracker (nuplan-devkit's LQRTracker, batched over trajectories as
tuplan_garage's PDM-Closed runs it): the commands (acceleration, steering rate) that make the
kinematic bicycle (motion/bicycle.lagged_bicycle_step) follow reference poses.

The reference poses [B, N, 3] (rear-axle x, y, heading at steps of dt) are first turned into
velocity and curvature profiles by two regularised least-squares fits (`fit_velocity_curvature`):
displacement_j = dt v_j (cos psi_j, sin psi_j) with v_j = v_0 + dt sum_{i<j} a_i, the accelerations'
differences penalised by `jerk_penalty`; heading change_j = dt v_j kappa_j with
kappa_j = kappa_0 + dt sum_{i<j} kappa'_i, the curvature rates penalised by `curvature_rate_penalty`.

At each step the tracker solves two one-step LQR problems over a lookahead of `tracking_horizon`
steps, the acceleration held over it:
- longitudinal, state v, input a: v_N = v_0 + N dt a, the velocity error at the lookahead weighted
  q_longitudinal, the input r_longitudinal;
- lateral, state (lateral error, heading error, steering angle), input steering rate, linearised
  about the velocity profile that acceleration gives and the reference curvature:
  e' = v theta, theta' = v (delta / L - kappa), delta' = steering rate, weights q_lateral, r_lateral.
Where the reference and the vehicle are both below `stopping_velocity`, a proportional stopping
controller gives the acceleration and a zero steering rate instead.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.angles import unit_circle_angle

#: The initial curvature's own tiny penalty: keeps the curvature fit regular at zero speed.
INITIAL_CURVATURE_PENALTY = 1e-10


@dataclass(frozen=True)
class LqrParameters:
    """nuPlan's LQR tracker settings (nuplan-devkit's lqr_tracker.yaml, the defaults PDM-Closed uses)."""

    q_longitudinal: float = 10.0  #: velocity error weight
    r_longitudinal: float = 1.0  #: acceleration weight
    q_lateral: tuple[float, float, float] = (1.0, 10.0, 0.0)  #: lateral error, heading error, steering angle
    r_lateral: float = 1.0  #: steering rate weight
    tracking_horizon: int = 10  #: lookahead [steps]
    jerk_penalty: float = 1e-4
    curvature_rate_penalty: float = 1e-2
    stopping_proportional_gain: float = 0.5
    stopping_velocity: float = 0.2  #: [m/s]

    def __post_init__(self) -> None:
        if not (isinstance(self.tracking_horizon, int) and self.tracking_horizon > 1):
            raise ValueError(f"LqrParameters.tracking_horizon={self.tracking_horizon!r} must be an int > 1, e.g. 10")
        if self.jerk_penalty <= 0 or self.curvature_rate_penalty <= 0:
            raise ValueError("LqrParameters.jerk_penalty and curvature_rate_penalty must be > 0, e.g. 1e-4 and 1e-2")


def _integrate(initial: np.ndarray, rates: np.ndarray, dt: float) -> np.ndarray:
    """Profiles [B, n + 1] from initial values [B] and rates [B, n]."""
    return initial[:, None] + np.concatenate([np.zeros((len(initial), 1)), np.cumsum(rates * dt, axis=1)], axis=1)


def _regularised_least_squares(A: np.ndarray, y: np.ndarray, penalty: np.ndarray) -> np.ndarray:
    """argmin_x |A x - y|^2 + x^T penalty x, batched: A [B, m, n], y [B, m], penalty [n, n] -> [B, n]."""
    At = np.transpose(A, (0, 2, 1))
    return np.linalg.solve(At @ A + penalty[None], np.einsum("bij,bj->bi", At, y)[..., None])[..., 0]


def fit_velocity_curvature(poses: np.ndarray, dt: float, jerk_penalty: float,
                           curvature_rate_penalty: float) -> tuple[np.ndarray, np.ndarray]:
    """(velocity [B, N - 1], curvature [B, N - 1]) of reference poses [B, N, 3] (x, y, heading), N >= 4."""
    poses = np.asarray(poses, np.float64)
    B, N = poses.shape[:2]
    M = N - 1  # displacements
    if M < 3:
        raise ValueError(f"fit_velocity_curvature needs at least 4 poses, got {N}")
    step = np.diff(poses, axis=1)
    heading_step = unit_circle_angle(step[..., 2])  # [B, M]
    direction = np.stack([np.cos(poses[:, :-1, 2]), np.sin(poses[:, :-1, 2])], axis=-1)  # [B, M, 2]
    # Unknowns (v_0, a_0 .. a_{M-2}): displacement j uses v_0 and the accelerations before it.
    before = np.tri(M, M - 1, -1)  # [M, M - 1]: a_i enters displacement j for i < j
    A = np.concatenate([np.full((M, 1), dt), before * dt * dt], axis=1)[None, :, None, :] * direction[..., None]
    A = A.reshape(B, 2 * M, M)
    jerk = np.diff(np.eye(M - 1), axis=0)  # [M - 2, M - 1] acceleration differences
    R = np.concatenate([np.zeros((M - 2, 1)), jerk], axis=1)
    x = _regularised_least_squares(A, step[..., :2].reshape(B, 2 * M), jerk_penalty * R.T @ R)
    velocity = _integrate(x[:, 0], x[:, 1:], dt)  # [B, M]
    # Unknowns (kappa_0, kappa'_0 .. kappa'_{M-2}): heading change j = dt v_j kappa_j.
    C = np.concatenate([np.ones((M, 1)), np.tri(M, M - 1, -1) * dt], axis=1)[None] * (velocity * dt)[..., None]
    penalty = curvature_rate_penalty * np.eye(M)
    penalty[0, 0] = INITIAL_CURVATURE_PENALTY
    k = _regularised_least_squares(C, heading_step, penalty)
    return velocity, _integrate(k[:, 0], k[:, 1:], dt)


class LqrTracker:
    """Tracks reference poses [B, N, 3] (rear axle, steps of dt) with a bicycle of `wheelbase` [m]."""

    def __init__(self, poses: np.ndarray, dt: float, wheelbase: float, params: LqrParameters = LqrParameters()) -> None:
        self.poses = np.asarray(poses, np.float64)
        self.dt, self.wheelbase, self.params = float(dt), float(wheelbase), params
        self.velocity, self.curvature = fit_velocity_curvature(self.poses, dt, params.jerk_penalty,
                                                               params.curvature_rate_penalty)

    def _references(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """(reference velocity [B] at the lookahead, curvature profile [B, horizon]) from pose `step` on."""
        h = self.params.tracking_horizon
        last = self.velocity.shape[1] - 1
        ref = min(step + h, last)
        curvature = np.repeat(self.curvature[:, ref:ref + 1], h, axis=1)
        curvature[:, :ref - step] = self.curvature[:, step:ref]
        return self.velocity[:, ref], curvature

    def _lateral_command(self, error0: np.ndarray, velocity: np.ndarray, curvature: np.ndarray) -> np.ndarray:
        """Steering rate [B] from the lateral state [B, 3] and the velocity and curvature profiles [B, horizon].

        The lookahead error is A e0 + G u + g, each step's transition [[1, v dt, 0], [0, 1, v dt / L],
        [0, 0, 1]] and input (0, 0, dt); A stays upper unitriangular, so its three free entries, G's
        and g's are propagated as [B] arrays."""
        B, dt, p = len(error0), self.dt, self.params
        c_all = velocity * dt  # [B, horizon] each step's v dt, v dt / L and v kappa dt
        d_all, turn = c_all / self.wheelbase, -(velocity * curvature * dt)
        # Rows (A's entry, G's, g's): first (a02, g0, f0) gains c times second (a12, g1, f1), which
        # gains (d, d g2, -v kappa dt); g2 (the same for all) gains dt.
        first, second, a01, g2 = np.zeros((3, B)), np.zeros((3, B)), np.zeros(B), 0.0
        for i in range(velocity.shape[1]):
            c, d = c_all[:, i], d_all[:, i]
            first = first + c * second
            a01 = a01 + c
            second = second + np.stack([d, d * g2, turn[:, i]])
            g2 = g2 + dt
        (a02, g0, f0), (a12, g1, f1), g2 = first, second, np.full(B, g2)
        e, theta, delta = error0.T
        free = np.stack([e + a01 * theta + a02 * delta + f0, theta + a12 * delta + f1, delta], axis=1)
        free[:, 1:] = unit_circle_angle(free[:, 1:])  # the lookahead error with no steering rate
        q = np.asarray(p.q_lateral)
        G = np.stack([g0, g1, g2], axis=1)
        return -(G * q * free).sum(1) / ((G * q * G).sum(1) + p.r_lateral)

    def command(self, step: int, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(acceleration [B], steering rate [B]) for lagged-bicycle states [B, 6] at pose index `step`."""
        p, dt = self.params, self.dt
        ref_pose = self.poses[:, step]
        dxy = states[:, :2] - ref_pose[:, :2]
        lateral = -dxy[:, 0] * np.sin(ref_pose[:, 2]) + dxy[:, 1] * np.cos(ref_pose[:, 2])
        heading = unit_circle_angle(states[:, 2] - ref_pose[:, 2])
        v0 = states[:, 3]
        ref_v, curvature = self._references(step)
        horizon_s = p.tracking_horizon * dt
        accel = -horizon_s * p.q_longitudinal * (v0 - ref_v) / (horizon_s * p.q_longitudinal * horizon_s
                                                                + p.r_longitudinal)
        velocity = v0[:, None] + accel[:, None] * dt * np.arange(p.tracking_horizon)[None]
        rate = self._lateral_command(np.stack([lateral, heading, states[:, 5]], axis=1), velocity, curvature)
        stopping = (ref_v <= p.stopping_velocity) & (v0 <= p.stopping_velocity)
        accel = np.where(stopping, -p.stopping_proportional_gain * (v0 - ref_v), accel)
        return accel, np.where(stopping, 0.0, rate)
