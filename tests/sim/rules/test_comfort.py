"""nuPlan's comfort checks: batched over trajectories as PDM-Closed runs them, equal to the metric
run trajectory by trajectory, and the bounds on known signals."""
import numpy as np
import pytest
from scipy.signal import savgol_filter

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


# --- the accelerations the states carry, filtered as nuPlan filters them ---------------------------
# Expected values are nuPlan's formulas by hand: its longitudinal acceleration is the states'
# acceleration through a Savitzky-Golay fit of window 8, order 2. For a step of height h between
# two plateaus (>= 8 states each) that fit overshoots by 3/32 h at its worst window (least squares
# of a parabola on 8 points of which 3 or 4 are on the far side of the step): 0 -> -4.0 reads
# -4.375, 0 -> -3.8 reads -3.8 * 35/32 = -4.15625.

def _braking(plateau: float, jerk: float | None = None, n: int = 40) -> np.ndarray:
    """[2 n] accelerations: n states at 0, then braking to `plateau`, as a step or at `jerk` [m/s^3]."""
    after = np.full(n, plateau) if jerk is None else np.maximum(-jerk * DT * np.arange(1, n + 1), plateau)
    return np.concatenate([np.zeros(n), after])


def _signals(lon: np.ndarray, lat: np.ndarray | None = None, heading: np.ndarray | None = None) -> dict:
    from sim.rules.comfort import comfort_signals_from_acceleration

    zeros = np.zeros_like(lon)
    return comfort_signals_from_acceleration(lon, zeros if lat is None else lat,
                                             zeros if heading is None else heading, DT)


def test_a_braking_step_to_minus_4_fails_at_nuplans_minus_4_375():
    ext = comfort_extremes(_signals(_braking(-4.0)))
    assert ext["lon_accel_min"] == pytest.approx(-4.375, abs=1e-9)
    assert not comfort_passes(ext)["lon_accel"]


def test_a_braking_step_to_minus_3_8_fails():
    # -3.8 * 35 / 32 = -4.15625 < -4.05 (the speed-derivative path reads -3.91 and passes).
    ext = comfort_extremes(_signals(_braking(-3.8)))
    assert ext["lon_accel_min"] == pytest.approx(-4.15625, abs=1e-9)
    assert not comfort_passes(ext)["lon_accel"]


def test_the_same_braking_entered_at_4_m_s3_passes():
    # A ramp of -0.4 m/s^2 per state to the -4.0 plateau: the order-2 fit over the ramp's knee
    # undershoots by 0.0375 (window 8 at the corner: 3 of 8 points on the plateau), -4.0375 >= -4.05.
    ext = comfort_extremes(_signals(_braking(-4.0, jerk=4.0)))
    assert ext["lon_accel_min"] == pytest.approx(-4.0375, abs=1e-9)
    assert comfort_passes(ext)["lon_accel"]


def test_jerk_steps_read_as_the_window_15_derivative_of_the_filtered_acceleration():
    # A ramp at 2 m/s^3 from -2.2 to +2.2 m/s^2 (23 states) between plateaus (jerk steps 0 -> 2 -> 0):
    # at the ramp's middle state both filters (half windows 4 and 7) see only the ramp, on which the
    # smoothed acceleration is linear, so the window-15 order-2 derivative reads the jerk, 2, exactly;
    # the 4.13 m/s^3 lon-jerk bound is met everywhere.
    lon = np.concatenate([np.full(20, -2.2), -2.2 + 0.2 * np.arange(23), np.full(20, 2.4)])
    sig = _signals(lon)
    assert sig["lon_jerk"][31] == pytest.approx(2.0, abs=1e-9)
    assert comfort_passes(comfort_extremes(sig))["lon_jerk"]
    # A step in acceleration of height h (an unbounded jerk) reads h x 225/224 after nuPlan's two
    # filters (the window-15 slope across the window-8 smoothed step): braking 0 -> -4.0 reads
    # 4.018 m/s^3 and passes the jerk checks, 0 -> -4.2 reads 4.219 and fails them.
    for plateau, passes in ((-4.0, True), (-4.2, False)):
        ext = comfort_extremes(_signals(_braking(plateau)))
        assert ext["lon_jerk_max_abs"] == pytest.approx(-plateau * 225 / 224, abs=1e-9)
        assert ext["jerk_max_abs"] == pytest.approx(-plateau * 225 / 224, abs=1e-9)
        assert bool(comfort_passes(ext)["lon_jerk"]) is passes


def test_yaw_ramps_are_read_from_the_heading():
    # Heading psi = 0.5 t^2 / 2 (yaw acceleration 0.5 rad/s^2 constant): the order-3 second
    # derivative reads 0.5 exactly; the yaw rate 0.5 t reaches 0.95 at the last state (t = 1.9 s),
    # within the 0.95 rad/s bound only just.
    t = np.arange(20) * DT
    sig = _signals(np.zeros(20), heading=0.25 * t ** 2)
    np.testing.assert_allclose(sig["yaw_accel"], 0.5, atol=1e-9)
    np.testing.assert_allclose(sig["yaw_rate"], 0.5 * t, atol=1e-9)
    # A yaw-acceleration ramp to 2 rad/s^2 fails the 1.93 rad/s^2 bound.
    fast = _signals(np.zeros(20), heading=1.0 * t ** 2)
    assert not comfort_passes(comfort_extremes(fast))["yaw_accel"]


def test_the_speed_path_is_the_acceleration_path_on_derived_accelerations():
    from sim.rules.comfort import comfort_signals_from_acceleration

    rng = np.random.default_rng(3)
    speed = 10 + np.cumsum(rng.normal(0, 0.3, 40))
    heading = np.cumsum(rng.normal(0, 0.02, 40))
    via_speed = comfort_signals(speed, heading, DT)
    lon = savgol_filter(speed, 5, 2, deriv=1, delta=DT)
    yaw_rate = savgol_filter(heading, 5, 2, deriv=1, delta=DT)
    direct = comfort_signals_from_acceleration(lon, speed * yaw_rate, heading, DT)
    for name in via_speed:
        np.testing.assert_allclose(via_speed[name], direct[name], atol=1e-12)
