"""PDM-Closed's set-up: the proposals (lateral offsets x target-speed fractions), the horizon, the
IDM that drives each proposal's speed, the pure-pursuit tracker that steers it, the drivable-area
check and the perception range.

Published PDM-Closed: 3 lateral offsets x 5 target speeds (15 proposals), 4 s at 10 Hz.

Perception: PDM sees every vehicle within PERCEPTION_RADIUS_M of the ego (constant velocity), the
one perception range of every policy (sim/loop/policies/closed_loop_config.py, 180 m: the stopping
distance from the scenes' 30 m/s top speed).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from motion.idm import IDM_EXPONENT
from sim.loop.policies.closed_loop_config import CLOSED_LOOP_PLANNER_OVERRIDES, PERCEPTION_RANGE_M

#: The proposals' lateral offsets [m] from the centre line, the centre line first: ties go to it.
LATERAL_OFFSETS_M = (0.0, -1.0, 1.0)
#: The proposals' target speeds, as fractions of the line's speed limit.
SPEED_FRACTIONS = (1.0, 0.8, 0.6, 0.4, 0.2)
#: The proposals' horizon: 4 s at 10 Hz.
HORIZON_STEPS = 40
#: PDM's perception range [m]: every policy's (closed_loop_config.PERCEPTION_RANGE_M).
PERCEPTION_RADIUS_M = PERCEPTION_RANGE_M


@dataclass(frozen=True)
class IdmParameters:
    """The proposals' longitudinal model (Treiber's IDM, motion/idm.py)."""

    max_acceleration: float = 1.5  #: a [m/s^2] (within nuPlan's 2.40 comfort bound)
    comfortable_deceleration: float = 3.0  #: b [m/s^2]
    time_headway: float = 1.5  #: T [s]
    min_gap: float = 2.0  #: s0, bumper to bumper [m]
    exponent: float = IDM_EXPONENT  #: delta
    #: A forecast counts as the leader when its centre is within this much of the ego's corridor
    #: (half the widths summed) laterally [m].
    corridor_margin: float = 0.5


@dataclass(frozen=True)
class TrackerParameters:
    """Pure pursuit on the shifted centre line."""

    min_lookahead_m: float = 6.0
    lookahead_time_s: float = 0.8  #: lookahead = max(min_lookahead_m, lookahead_time_s * v)


@dataclass(frozen=True)
class PdmConfig:
    """PDM-Closed's set-up (see the module docstring); checked on construction."""

    lateral_offsets: tuple[float, ...] = LATERAL_OFFSETS_M
    speed_fractions: tuple[float, ...] = SPEED_FRACTIONS
    horizon_steps: int = HORIZON_STEPS
    idm: IdmParameters = field(default_factory=IdmParameters)
    tracker: TrackerParameters = field(default_factory=TrackerParameters)
    #: Proposals' acceleration bounds [m/s^2]: the closed-loop planner's (closed_loop_config.py).
    acceleration_range: tuple[float, float] = CLOSED_LOOP_PLANNER_OVERRIDES["acceleration_range"]
    #: Lane samples for the drivable area, every this many metres; a box corner is on the road
    #: within half the lane's width plus the tolerance of a lane sample [m] (sim/rules/drivable_area.py).
    drivable_spacing_m: float = 1.0
    drivable_tolerance_m: float = 0.25
    perception_radius_m: float = PERCEPTION_RADIUS_M

    def __post_init__(self) -> None:
        if not self.lateral_offsets or not self.speed_fractions:
            raise ValueError("PdmConfig.lateral_offsets and speed_fractions must not be empty, e.g. (-1, 0, 1)")
        if any(not 0.0 < f <= 1.5 for f in self.speed_fractions):
            raise ValueError(f"PdmConfig.speed_fractions={self.speed_fractions} must lie in (0, 1.5], e.g. 0.2-1.0")
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 2):
            raise ValueError(f"PdmConfig.horizon_steps={self.horizon_steps!r} must be an int >= 2, e.g. 40")
        lo, hi = self.acceleration_range
        if not lo < 0 < hi:
            raise ValueError(f"PdmConfig.acceleration_range={self.acceleration_range} must satisfy min < 0 < max")
