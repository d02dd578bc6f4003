"""Closed-loop metrics on hand-built logs with known answers."""
import numpy as np
import pytest

from motion.boxes import box_corners, box_distance, boxes_overlap
from sim.evaluation import metrics
from sim.rules.ttc import TTC_HORIZON_S
from tests.sim.episode_fixtures import build_log, constant_speed_track

STEPS = 60


def _stop_after(track: np.ndarray, step: int) -> np.ndarray:
    """Hold the vehicle still from `step` on (highway-env stops crashed vehicles)."""
    out = track.copy()
    out[step:, :2] = track[step, :2]
    out[step:, 3] = 0.0
    return out


def _collide(tracks, crashed_step=None, **kwargs):
    crashed = {vid: crashed_step for vid in tracks} if crashed_step is not None else None
    return metrics.episode_metrics(build_log(tracks, crashed=crashed, **kwargs))


def test_ego_into_a_moving_lead_is_an_active_front_collision_at_fault():
    # Ego 20 m/s from x=0, lead 10 m/s from x=30: bumpers meet after (30 - 5) / 10 = 2.5 s.
    # highway-env logs the speeds of the contact step, then stops crashed vehicles.
    ego = _stop_after(constant_speed_track(0.0, 0.0, 20.0, STEPS), 26)
    lead = _stop_after(constant_speed_track(30.0, 0.0, 10.0, STEPS), 26)
    m = _collide({0: ego, 1: lead}, 25, termination="ego_collision")
    assert m["ego_collision"] is True and m["ego_collisions"] == 1
    assert m["collision_step"] == 25 and m["collision_with"] == 1
    assert m["collision_type"] == "ACTIVE_FRONT" and m["collision_at_fault"] is True and m["at_fault_collision"]
    assert m["collision_delta_v_mps"] == pytest.approx(5.0)  # 2000 / 4000 * |20 - 10|
    assert m["background_crashed_vehicles"] == 0


def test_ego_rear_ended_by_a_moving_car_is_not_at_fault():
    follower = constant_speed_track(0.0, 0.0, 20.0, STEPS)
    ego = constant_speed_track(30.0, 0.0, 10.0, STEPS)
    m = _collide({0: ego, 1: follower}, 25)
    assert m["ego_collision"] is True and m["collision_type"] == "ACTIVE_REAR"
    assert m["collision_at_fault"] is False and m["at_fault_collision"] is False
    # delta-v = 2000 / 4000 * |10 - 20| = 5 m/s.
    assert m["collision_delta_v_mps"] == pytest.approx(5.0)


def test_a_stopped_ego_is_never_at_fault():
    ego = constant_speed_track(30.0, 0.0, 0.0, STEPS)
    follower = constant_speed_track(0.0, 0.0, 20.0, STEPS)
    m = _collide({0: ego, 1: follower})
    assert m["collision_type"] == "STOPPED_EGO" and m["at_fault_collision"] is False
    # Front into the stopped one is the ego's fault: a stopped track.
    m = _collide({0: follower, 1: ego})
    assert m["collision_type"] == "STOPPED_TRACK" and m["at_fault_collision"] is True


def test_ego_front_into_a_crossing_cars_side_while_moving_is_at_fault():
    # Ego 6.5 m/s east from x=0 (front at x = 2.5 + 6.5 t); the other drives north at 10 m/s
    # along x = 10 (its side at x = 9), centred on the ego's path at t = 1 s: first contact at step 10.
    ego = constant_speed_track(0.0, 0.0, 6.5, STEPS)
    crossing = constant_speed_track(10.0, -10.0, 10.0, STEPS, heading=np.pi / 2)
    m = _collide({0: ego, 1: crossing})
    assert m["collision_step"] == 10 and m["collision_type"] == "ACTIVE_FRONT" and m["at_fault_collision"] is True
    # delta-v = 1/2 sqrt(6.5^2 + 10^2) (perpendicular).
    assert m["collision_delta_v_mps"] == pytest.approx(0.5 * np.hypot(6.5, 10.0))


def _drifting(y0: float, vy: float, x0: float, v: float) -> np.ndarray:
    """Heading east at v, drifting sideways at vy (a lane change seen as boxes)."""
    track = constant_speed_track(x0, y0, v, STEPS)
    track[:, 1] = y0 + vy * np.arange(STEPS) * 0.1
    return track


def test_lateral_touch_is_at_fault_only_while_the_ego_changes_lanes():
    # Lanes at y = 0 and y = 4 (4 m wide). The other car's centre 2 m behind the ego's (not
    # behind its rear axle, its box short of the ego's front edge): a side-to-side touch.
    # (x from 10 m: the ego's box lies inside the lanes, which start at x = 0.)
    alongside = constant_speed_track(8.0, 4.0, 10.0, STEPS)
    changing = _drifting(0.0, 1.0, 10.0, 10.0)  # the ego drifts left into the other's lane
    m = _collide({0: changing, 1: alongside})
    assert m["collision_type"] == "ACTIVE_LATERAL" and m["at_fault_collision"] is True
    assert m["straddling_s"] > 0.0
    # The same touch with the ego in its lane and the other drifting into it: not at fault.
    keeping = constant_speed_track(10.0, 0.0, 10.0, STEPS)
    intruder = _drifting(4.0, -1.0, 8.0, 10.0)
    m = _collide({0: keeping, 1: intruder})
    assert m["collision_type"] == "ACTIVE_LATERAL" and m["at_fault_collision"] is False
    assert m["straddling_s"] == 0.0 and m["drivable_area_ok"] is True


def test_background_crash_is_reported_not_charged():
    ego = constant_speed_track(0.0, 0.0, 10.0, STEPS)
    a = _stop_after(constant_speed_track(50.0, 4.0, 20.0, STEPS), 10)
    b = _stop_after(constant_speed_track(57.0, 4.0, 5.0, STEPS), 10)
    m = metrics.episode_metrics(build_log({0: ego, 1: a, 2: b}, crashed={1: 10, 2: 10}))
    assert m["ego_collision"] is False and m["at_fault_collision"] is False
    assert m["background_crashed_vehicles"] == 2 and m["background_crash_events"] == 1


def test_collision_during_warmup_is_not_the_policys():
    ego = _stop_after(constant_speed_track(0.0, 0.0, 20.0, STEPS), 5)
    lead = _stop_after(constant_speed_track(10.0, 0.0, 10.0, STEPS), 5)
    m = metrics.episode_metrics(build_log({0: ego, 1: lead}, crashed={0: 5, 1: 5}, warmup_steps=20))
    # Crashed before takeover and still crashed: flagged as a warm-up collision.
    assert m["ego_collision_in_warmup"] is True


def test_ttc_of_two_boxes_closing_at_known_speed():
    # Ego 20 m/s towards a stopped car 30 m ahead: the 25 m gap closes in 1.25 s,
    # so on nuPlan's 0.1 s grid the first overlap is at 1.3 s; each step later 0.1 s less.
    ego = constant_speed_track(0.0, 0.0, 20.0, 6)
    parked = constant_speed_track(30.0, 0.0, 0.0, 6)
    log = build_log({0: ego, 1: parked})
    ttc = metrics.time_to_collision(log)
    np.testing.assert_allclose(ttc[:5], [1.3, 1.2, 1.1, 1.0, 0.9], atol=1e-9)
    m = metrics.episode_metrics(log)
    assert m["min_ttc_s"] == pytest.approx(0.8)  # the last logged step (5) too
    assert m["ttc_ok"] is False  # below nuPlan's 0.95 s bound
    assert m["min_distance_m"] == pytest.approx(25.0 - 20.0 * 0.1 * 5, abs=1e-4)


def test_ttc_ignores_vehicles_behind_and_in_other_lanes():
    ego = constant_speed_track(0.0, 0.0, 10.0, 10)
    faster_behind = constant_speed_track(-20.0, 0.0, 30.0, 10)
    next_lane = constant_speed_track(5.0, 4.0, 0.0, 10)
    m = metrics.episode_metrics(build_log({0: ego, 1: faster_behind, 2: next_lane}))
    assert m["min_ttc_s"] == TTC_HORIZON_S and m["ttc_ok"] is True


def test_box_geometry():
    a = box_corners(np.array([0.0, 0.0]), 0.0, 5.0, 2.0)
    b = box_corners(np.array([8.0, 0.0]), np.pi / 2, 5.0, 2.0)  # rotated: spans x 7..9
    assert not boxes_overlap(a, b)
    assert box_distance(a, b) == pytest.approx(7.0 - 2.5)
    c = box_corners(np.array([3.0, 1.0]), 0.3, 5.0, 2.0)
    assert boxes_overlap(a, c) and box_distance(a, c) == 0.0


def test_progress_speed_and_comfort_of_smooth_driving():
    ego = constant_speed_track(0.0, 0.0, 10.0, STEPS)
    m = metrics.episode_metrics(build_log({0: ego}))
    assert m["progress_m"] == pytest.approx(10.0 * 0.1 * (STEPS - 1), abs=1e-3)
    assert m["mean_speed_mps"] == pytest.approx(10.0)
    assert m["comfortable"] is True and m["offroad"] is False
    assert m["route_completion"] == pytest.approx(59.0 / 400.0, abs=1e-3)


def test_hard_braking_fails_the_longitudinal_comfort_check():
    t = np.arange(STEPS) * 0.1
    v = np.maximum(20.0 - 6.0 * t, 0.0)  # -6 m/s^2, beyond nuPlan's -4.05
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    ego = np.stack([x, np.zeros(STEPS), np.zeros(STEPS), v], axis=1)
    m = metrics.episode_metrics(build_log({0: ego}))
    assert m["comfort_lon_accel_ok"] is False and m["comfortable"] is False
    assert m["comfort_lon_accel_min"] == pytest.approx(-6.0, abs=0.5)
    assert m["comfort_yaw_rate_ok"] is True


def test_online_prediction_error_against_what_happened():
    steps, horizon = 45, 30
    ego = constant_speed_track(0.0, 0.0, 10.0, steps)
    other = constant_speed_track(20.0, 4.0, 10.0, steps)
    preds = {}
    for s in range(steps - horizon - 1):
        future = np.stack([ego[s + 1:s + 1 + horizon, :2], other[s + 1:s + 1 + horizon, :2]])  # [2, T, 2]
        modes = np.repeat(future[:, None], 6, axis=1).copy()
        modes[:, 1:] += np.array([0.0, 1.0])  # modes 1..5 one metre off, mode 0 exact
        preds[s] = modes
    m = metrics.episode_metrics(build_log({0: ego, 1: other}, predictions=preds))
    assert m["pred_count"] == steps - horizon - 1  # the ego's own predictions are not scored
    assert m["pred_min_ade_m"] == pytest.approx(0.0, abs=0.01)
    assert m["pred_top_fde_m"] == pytest.approx(0.0, abs=0.01)  # uniform probs: argmax is mode 0


def test_no_predictions_gives_none_not_nan():
    m = metrics.episode_metrics(build_log({0: constant_speed_track(0.0, 0.0, 10.0, 20)}))
    assert m["pred_min_ade_m"] is None and m["pred_count"] == 0
    assert all(not (isinstance(v, float) and np.isnan(v)) for v in m.values())


def test_road_compliance_off_the_road_and_against_the_lane_direction():
    # Lanes at y = 0 and 4 (strips up to y = 6): an ego at y = 9 has corners 2 m beyond them.
    m = metrics.episode_metrics(build_log({0: constant_speed_track(10.0, 9.0, 10.0, 30)}))
    assert m["drivable_area_ok"] is False
    # Driving west along an eastbound lane at 10 m/s: 9 m against the lane in a 1 s window -> 0.
    wrong_way = constant_speed_track(300.0, 0.0, 10.0, 30, heading=np.pi)
    m = metrics.episode_metrics(build_log({0: wrong_way}))
    assert m["against_direction_max_m"] == pytest.approx(10.0, abs=1e-3) and m["driving_direction_score"] == 0.0
    # Reversing slowly (4 m in a second, heading east): half.
    backwards = constant_speed_track(300.0, 0.0, -4.0, 30)
    assert metrics.episode_metrics(build_log({0: backwards}))["driving_direction_score"] == 0.5
    # Keeping to the lane: no violation, no straddling.
    m = metrics.episode_metrics(build_log({0: constant_speed_track(10.0, 4.0, 10.0, 30)}))
    assert m["drivable_area_ok"] is True and m["straddling_s"] == 0.0 and m["driving_direction_score"] == 1.0


def _accelerating_track(accel: np.ndarray, v0: float = 15.0) -> np.ndarray:
    """[len(accel), 4] x, y, psi, v of a straight track driven at the given accelerations [m/s^2]."""
    v = v0 + np.concatenate([[0.0], np.cumsum(accel[:-1] * 0.1)])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.1)])
    return np.stack([x, np.zeros_like(x), np.zeros_like(x), v], axis=1)


WARMUP = 20


def test_a_smooth_ramp_from_the_takeover_is_judged_without_the_filters_edge_effect():
    # Braking at -1 m/s^2 in the warm-up; the policy ramps to +2 m/s^2 at 3.5 m/s^3, inside nuPlan's
    # 4.13, from its first step (as the planner does after a takeover).
    accel = np.concatenate([np.full(WARMUP, -1.0),
                            np.minimum(-1.0 + 3.5 * 0.1 * np.arange(1, STEPS - WARMUP + 1), 2.0)])
    track = _accelerating_track(accel)
    m = metrics.episode_metrics(build_log({0: track}, warmup_steps=WARMUP))
    assert m["comfort_lon_jerk_ok"] is True and m["comfort_lon_jerk_max_abs"] <= 3.5
    # Filtered from the takeover on alone, the Savitzky-Golay fit extrapolates at the trace's start.
    alone = metrics.comfort_checks(track[WARMUP:, 3], track[WARMUP:, 2], 0.1)
    assert alone["comfort_lon_jerk_ok"] is False and alone["comfort_lon_jerk_max_abs"] > 4.13


def test_a_jump_in_acceleration_at_the_takeover_is_seen():
    # Braking at -3 m/s^2 in the warm-up, then +2 m/s^2 from the policy's first step: a 5 m/s^2 step.
    accel = np.concatenate([np.full(WARMUP, -3.0), np.full(STEPS - WARMUP, 2.0)])
    track = _accelerating_track(accel, v0=20.0)
    m = metrics.episode_metrics(build_log({0: track}, warmup_steps=WARMUP))
    assert m["comfort_lon_jerk_ok"] is False
    # The warm-up alone is not judged: constant braking there, then constant speed, passes.
    calm = _accelerating_track(np.concatenate([np.full(WARMUP - 14, -3.0), np.zeros(STEPS - WARMUP + 14)]), v0=20.0)
    assert metrics.episode_metrics(build_log({0: calm}, warmup_steps=WARMUP))["comfortable"] is True


def test_comfort_filters_the_realised_acceleration_when_the_log_has_it():
    # A braking step from 0 to -3.8 m/s^2 at the policy's 10th step. The realised accelerations
    # through nuPlan's window-8 order-2 filter read -3.8 * 35/32 = -4.156 (fails -4.05); the speed
    # derivative (window 5) smooths the step first and reads about -3.91 (passes).
    accel = np.concatenate([np.zeros(WARMUP + 10), np.full(STEPS - WARMUP - 10, -3.8)])
    track = _accelerating_track(accel, v0=25.0)
    m = metrics.episode_metrics(build_log({0: track}, warmup_steps=WARMUP, realised=True))
    assert m["comfort_source"] == metrics.COMFORT_FROM_REALISED
    assert m["comfort_lon_accel_min"] == pytest.approx(-3.8 * 35 / 32, abs=1e-5)
    assert m["comfort_lon_accel_ok"] is False
    old = metrics.episode_metrics(build_log({0: track}, warmup_steps=WARMUP))
    assert old["comfort_source"] == metrics.COMFORT_FROM_SPEED
    assert old["comfort_lon_accel_min"] == pytest.approx(-3.91, abs=0.01) and old["comfort_lon_accel_ok"] is True


def _four_way() -> list[np.ndarray]:
    """A crossing of 4 m lanes around the origin: approaches end at A (0, -10) from the south and at
    D (-10, 0) from the west; connectors A -> B (0, 10), A -> C (10, 0), D -> C, D -> B; exits leave
    B and C. Each of A, B, C, D joins three lane ends: the connectors' hull is the conflict area."""
    def line(a, b):
        return np.linspace(a, b, 41)

    a, b, c, d = [0.0, -10.0], [0.0, 10.0], [10.0, 0.0], [-10.0, 0.0]
    return [line([0.0, -200.0], a), line(a, b), line(a, c), line([-200.0, 0.0], d), line(d, c), line(d, b),
            line(b, [0.0, 200.0]), line(c, [200.0, 0.0])]


def test_a_stopped_ego_hit_inside_a_junction_is_reported_on_its_own_line():
    # The ego stands at (0, -2) facing north, its rear axle (2.5 m back) at (0, -4.5): inside the
    # conflict area. A car crossing east along y = 0 at 10 m/s from x = -30 reaches its side
    # (x = -1) with its front (x = -30 + 2.5 + 10 t) at t = 2.65 s: step 27 (the first overlap).
    north = np.pi / 2
    ego = constant_speed_track(0.0, -2.0, 0.0, STEPS, heading=north)
    crossing = constant_speed_track(-30.0, 0.0, 10.0, STEPS)
    m = _collide({0: ego, 1: crossing}, lanes=_four_way())
    assert m["collision_type"] == "STOPPED_EGO" and m["at_fault_collision"] is False
    assert m["collision_lines"] == ["STOPPED_IN_JUNCTION"] and m["stopped_in_junction_collisions"] == 1
    assert m["collision_step"] == 27
    # Stopped on the approach, 20 m before the junction, and rear-ended: a STOPPED_EGO line.
    waiting = constant_speed_track(0.0, -30.0, 0.0, STEPS, heading=north)
    follower = constant_speed_track(0.0, -60.0, 10.0, STEPS, heading=north)
    m = _collide({0: waiting, 1: follower}, lanes=_four_way())
    assert m["collision_lines"] == ["STOPPED_EGO"] and m["stopped_in_junction_collisions"] == 0


def test_ttc_is_zero_at_an_at_fault_collision_and_the_partner_drops_out():
    # The ego (20 m/s) runs into a lead at 10 m/s 30 m ahead: first overlap at step 25 (ACTIVE_FRONT,
    # at fault): nuPlan's TTC there is 0, and the lead counts no more afterwards.
    ego = constant_speed_track(0.0, 0.0, 20.0, 30)
    lead = constant_speed_track(30.0, 0.0, 10.0, 30)
    log = build_log({0: ego, 1: lead})
    m = metrics.episode_metrics(log)
    assert m["collision_step"] == 25 and m["at_fault_collision"] is True
    assert m["min_ttc_s"] == 0.0 and m["ttc_ok"] is False
    ttc = metrics.time_to_collision(log, None, metrics.ego_collisions(log, np.zeros(30, bool), np.zeros(30, bool)))
    assert ttc[25] == 0.0 and np.isinf(ttc[26:29]).all()
    # Before contact: the 25 m bumper gap closing at 10 m/s, 2.5 s at step 0 (0.5 s less every 5 steps).
    assert ttc[0] == pytest.approx(2.5) and ttc[20] == pytest.approx(0.5)
