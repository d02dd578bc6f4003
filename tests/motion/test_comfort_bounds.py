"""nuPlan's comfort bounds have one home (motion.comfort_bounds): the planner's defaults read it."""
from motion.comfort_bounds import MAX_ABS_LON_JERK, MAX_ABS_YAW_ACCEL, MAX_LON_ACCEL, MIN_LON_ACCEL
from planner.config import COMFORT_BRAKING, PlannerConfig


def test_the_planner_uses_nuplans_bounds():
    cfg = PlannerConfig()
    assert (cfg.acceleration_range[1], cfg.max_jerk, cfg.max_yaw_acceleration) == (
        MAX_LON_ACCEL, MAX_ABS_LON_JERK, MAX_ABS_YAW_ACCEL)
    assert MIN_LON_ACCEL < COMFORT_BRAKING < 0  # normal plans brake inside the bound
