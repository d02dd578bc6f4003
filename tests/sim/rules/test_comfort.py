"""nuPlan's comfort checks: batched over trajectories as PDM-Closed runs them, equal to the metric
run trajectory by trajectory, and the bounds on known signals."""
import numpy as np
import pytest

from motion.comfort_bounds import MAX_ABS_YAW_RATE, MAX_LON_ACCEL
from sim.evaluation.metrics import comfort_checks
from sim.rules.comfort import comfort_extremes, comfort_passes, comfort_signals, comfortable

DT = 0.1


def test_batched_comfort_equals_the_metric_per_trajectory():
    rng = np.random.default_rng(1)
    t = np.arange(41) * DT
    speed = 10 + np.cumsum(rng.normal(0, [[0.05], [0.3], [0.6], [0.0]], size=(4, 41)), axis=1)
    heading = np.stack([0.0 * t, 0.2 * np.sin(t), 1.5 * np.sin(2 * t), 0.01 * t])
    batched = comfortable(speed, heading, DT)
    single = [comfort_checks(speed[i], heading[i], DT)["comfortable"] for i in range(4)]
    assert batched.tolist() == single and any(single) and not all(single)


def test_constant_acceleration_and_turn_rate_read_exactly():
    # v = 10 + t, psi = 0.1 t: the filters reproduce polynomials of their order exactly; the lateral
    # acceleration v x yaw rate = 1.0 .. 1.29 m/s^2.
    t = np.arange(30) * DT
    signals = comfort_signals(10.0 + t, 0.1 * t, DT)
    np.testing.assert_allclose(signals["lon_accel"], 1.0, atol=1e-9)
    np.testing.assert_allclose(signals["yaw_rate"], 0.1, atol=1e-9)
    np.testing.assert_allclose(signals["lon_jerk"], 0.0, atol=1e-9)
    # The smoothing window (8 samples) is even: its fit is read half a step (0.005 m/s^2 here) late.
    np.testing.assert_allclose(signals["lat_accel"], 0.1 * (10.0 + t), atol=0.006)
    passes = comfort_passes(comfort_extremes(signals))
    assert all(bool(v) for v in passes.values())
    # Beyond the bounds: 3 m/s^2 > MAX_LON_ACCEL, 1.2 rad/s > MAX_ABS_YAW_RATE.
    fast = comfort_passes(comfort_extremes(comfort_signals(10.0 + 3.0 * t, 1.2 * t, DT)))
    assert 3.0 > MAX_LON_ACCEL and 1.2 > MAX_ABS_YAW_RATE
    assert not fast["lon_accel"] and not fast["yaw_rate"]
    with pytest.raises(ValueError, match="judged_from"):
        comfort_extremes(signals, judged_from=30)
