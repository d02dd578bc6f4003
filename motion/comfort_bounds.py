"""nuPlan's comfort bounds (nuplan.planning.metrics.evaluation_metrics.common.ego_*: the
ego_is_comfortable metric), on the ego's longitudinal and lateral acceleration, jerk, yaw rate
and yaw acceleration."""
from __future__ import annotations

MIN_LON_ACCEL = -4.05  #: [m/s^2]
MAX_LON_ACCEL = 2.40  #: [m/s^2]
MAX_ABS_LAT_ACCEL = 4.89  #: [m/s^2]
MAX_ABS_YAW_RATE = 0.95  #: [rad/s]
MAX_ABS_YAW_ACCEL = 1.93  #: [rad/s^2]
MAX_ABS_LON_JERK = 4.13  #: [m/s^3]
MAX_ABS_JERK = 8.37  #: [m/s^3]
