"""PDM-Closed's set-up as tuplan_garage publishes it (pdm_closed_planner.yaml and the classes' defaults):
the proposals (the centre line and its lateral offsets x target-speed fractions of the lane's speed
limit), the horizon, the IDM that drives each proposal along its path, nuPlan's LQR tracker and
lagged bicycle that simulate it, the emergency brake, the drivable-area check and the perception range.

Published PDM-Closed: 3 paths (centre line, -1 m, +1 m) x 5 target speeds (20-100 % of the limit),
15 proposals, 4 s at 10 Hz; the centre line's proposals first, slowest first, so ties go to the
slowest proposal on the centre line (the published argmax order).

Perception: PDM sees every vehicle within PERCEPTION_RADIUS_M of the ego (constant velocity), the
one perception range of every policy (sim/loop/policies/closed_loop_config.py, 180 m: the stopping
distance from the scenes' 30 m/s top speed).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from motion.bicycle import ACCEL_TIME_CONSTANT_S, STEERING_TIME_CONSTANT_S
from motion.comfort_bounds import MAX_LON_ACCEL, MIN_LON_ACCEL
from motion.lqr_tracker import LqrParameters
from sim.loop.policies.closed_loop_config import PERCEPTION_RANGE_M

#: The paths' lateral offsets [m] from the centre line, the centre line first (its progress is scored).
LATERAL_OFFSETS_M = (0.0, -1.0, 1.0)
#: The proposals' target speeds, as fractions of the lane's speed limit, slowest first.
SPEED_FRACTIONS = (0.2, 0.4, 0.6, 0.8, 1.0)
#: The proposals' horizon: 4 s at 10 Hz.
HORIZON_STEPS = 40
#: PDM's perception range [m]: every policy's (closed_loop_config.PERCEPTION_RANGE_M).
PERCEPTION_RADIUS_M = PERCEPTION_RANGE_M
#: tuplan_garage's IDM acceleration exponent (hard-coded in its BatchIDMPolicy).
PDM_IDM_EXPONENT = 10.0


@dataclass(frozen=True)
class IdmParameters:
    """The proposals' longitudinal model (tuplan_garage's BatchIDMPolicy; motion/idm.py)."""

    max_acceleration: float = 1.5  #: a [m/s^2]; IDM's output is clipped to [-b, a]
    comfortable_deceleration: float = 3.0  #: b [m/s^2]
    time_headway: float = 1.5  #: T [s]
    min_gap: float = 1.0  #: s0 [m]; the gap is also floored at it
    exponent: float = PDM_IDM_EXPONENT  #: delta
    fallback_target_speed: float = 15.0  #: v0 where the lane has no speed limit [m/s]
    #: The leading agent is looked up every this many steps (held in between).
    leader_update_steps: int = 2
    #: The driving corridor reaches the fastest target speed times this many steps ahead (the
    #: published 8 s output trajectory).
    corridor_steps: int = 80


@dataclass(frozen=True)
class EmergencyBrakeParameters:
    """tuplan_garage's PDMEmergencyBrake: brake when the best proposal meets an at-fault collision
    within `time_to_infraction_s` and the ego is no faster than `max_ego_speed`."""

    time_to_infraction_s: float = 2.0
    max_ego_speed: float = 5.0  #: [m/s]
    max_accel: float = MAX_LON_ACCEL  #: [m/s^2]
    min_accel: float = MIN_LON_ACCEL  #: [m/s^2]
    #: The brake's velocity controller: P gain above `slow_speed`, (P, D) gains at or below it.
    gain: float = 10.0
    slow_gains: tuple[float, float] = (4.0, 1.0)
    slow_speed: float = 0.2  #: [m/s]
    #: The brake reference's speed is this multiple of the controlled speed (published 11 / 10).
    reference_gain: float = 1.1


@dataclass(frozen=True)
class PdmConfig:
    """PDM-Closed's set-up (see the module docstring); checked on construction."""

    lateral_offsets: tuple[float, ...] = LATERAL_OFFSETS_M
    speed_fractions: tuple[float, ...] = SPEED_FRACTIONS
    horizon_steps: int = HORIZON_STEPS
    idm: IdmParameters = field(default_factory=IdmParameters)
    tracker: LqrParameters = field(default_factory=LqrParameters)
    accel_time_constant_s: float = ACCEL_TIME_CONSTANT_S
    steering_time_constant_s: float = STEERING_TIME_CONSTANT_S
    emergency_brake: EmergencyBrakeParameters = field(default_factory=EmergencyBrakeParameters)
    #: Lane samples for the lane strips, every this many metres; a box corner is on the road when
    #: it lies within a lane's strip (published: inside a drivable polygon, no tolerance) [m].
    lane_spacing_m: float = 1.0
    drivable_tolerance_m: float = 0.0
    perception_radius_m: float = PERCEPTION_RADIUS_M

    def __post_init__(self) -> None:
        if not self.lateral_offsets or not self.speed_fractions:
            raise ValueError("PdmConfig.lateral_offsets and speed_fractions must not be empty, e.g. (0, -1, 1)")
        if any(not 0.0 < f <= 1.5 for f in self.speed_fractions):
            raise ValueError(f"PdmConfig.speed_fractions={self.speed_fractions} must lie in (0, 1.5], e.g. 0.2-1.0")
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 4):
            raise ValueError(f"PdmConfig.horizon_steps={self.horizon_steps!r} must be an int >= 4, e.g. 40")
        if self.drivable_tolerance_m < 0:
            raise ValueError(f"PdmConfig.drivable_tolerance_m={self.drivable_tolerance_m} must be >= 0, e.g. 0")
