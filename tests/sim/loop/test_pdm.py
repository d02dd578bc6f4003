"""PDM-Closed as published: the LQR tracker and the lagged bicycle, the IDM references, each scorer
term on hand-built proposals, the emergency brake, the proposals on a real road, and (slow) the
policy in highway-env."""
from dataclasses import replace

import numpy as np
import pytest

from motion.bicycle import (ACCEL_TIME_CONSTANT_S, HIGHWAY_ENV_WHEELBASE, STEERING_TIME_CONSTANT_S,
                            centre_from_rear_axle, lagged_bicycle_step, rear_axle_from_centre)
from motion.lqr_tracker import LqrTracker
from predictor.prediction import Prediction
from motion.polyline import nearest_segment
from sim.loop.policies.pdm_closed.centre_line import CentreLine, SegmentBlocks, round_kinks
from sim.loop.policies.pdm_closed.config import PdmConfig
from sim.loop.policies.pdm_closed.ego_areas import BoxAreas
from sim.loop.policies.pdm_closed.emergency_brake import brake_states, needs_emergency_brake
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.proposals import Proposals, _Leaders, idm_step
from sim.loop.policies.pdm_closed.scorer import (WEIGHT_COMFORT, WEIGHT_PROGRESS, WEIGHT_TTC, choose_proposal,
                                                 score_proposals)

DT = 0.1
EGO = (5.0, 2.0)
L = HIGHWAY_ENV_WHEELBASE
H = 40


def _track(poses, start):
    """Rear-axle states [B, N, 6] of the lagged bicycle tracking poses [B, N, 3] from start [B, 6]."""
    tracker = LqrTracker(poses, DT, L)
    out = np.empty(poses.shape[:2] + (6,))
    out[:, 0] = start
    for k in range(poses.shape[1] - 1):
        accel, rate = tracker.command(k, out[:, k])
        out[:, k + 1] = lagged_bicycle_step(out[:, k], accel, rate, DT, L, np.pi / 4)
    return out


def test_lqr_tracker_follows_a_straight_and_a_curved_reference():
    t = np.arange(61) * DT
    straight = np.stack([10.0 * t, np.zeros_like(t), np.zeros_like(t)], -1)
    radius, speed = 30.0, 8.0
    angle = speed * t / radius
    curve = np.stack([radius * np.sin(angle), radius * (1 - np.cos(angle)), angle], -1)
    # Straight: 0.5 m to the side and 2 m/s slow at first; curve: on it, steering for its radius.
    start = np.array([[0.0, 0.5, 0.0, 8.0, 0.0, 0.0], [0.0, 0.0, 0.0, speed, 0.0, np.arctan(L / radius)]])
    states = _track(np.stack([straight, curve]), start)
    assert abs(states[0, -1, 1]) < 0.1 and abs(states[0, -1, 3] - 10.0) < 0.1 and abs(states[0, -1, 2]) < 0.02
    assert np.all(np.abs(states[0, :, 1]) <= 0.5 + 1e-9)  # no overshoot beyond the start
    radial = np.hypot(states[1, :, 0], states[1, :, 1] - radius) - radius
    assert np.abs(radial).max() < 0.25 and abs(states[1, -1, 3] - speed) < 0.05


def test_the_bicycle_lags_its_commands_and_matches_highway_env_from_the_rear_axle():
    state = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0])
    step = lagged_bicycle_step(state, 3.0, 1.0, DT, L, np.pi / 4)
    assert step[4] == pytest.approx(3.0 * DT / (DT + ACCEL_TIME_CONSTANT_S))  # a third of the command
    assert step[5] == pytest.approx(DT * 1.0 * DT / (DT + STEERING_TIME_CONSTANT_S))
    assert step[3] == pytest.approx(10.0 + DT * step[4]) and step[0] == pytest.approx(1.0)
    centre = np.array([3.0, 4.0, 0.3, 12.0])
    rear = rear_axle_from_centre(centre, 0.5, 0.1, L)
    np.testing.assert_allclose(centre_from_rear_axle(rear, L), centre)


def test_idm_uses_the_published_constants():
    cfg = PdmConfig()
    assert (cfg.idm.exponent, cfg.idm.min_gap, cfg.idm.max_acceleration, cfg.idm.comfortable_deceleration,
            cfg.idm.time_headway) == (10.0, 1.0, 1.5, 3.0, 1.5)
    assert len(cfg.lateral_offsets) * len(cfg.speed_fractions) == 15 and cfg.horizon_steps == 40
    free = _Leaders(np.full(2, 1e6), np.zeros(2), np.full(2, 2.5))
    _, v = idm_step(np.zeros(2), np.array([5.0, 10.0]), free, np.array([10.0, 10.0]), cfg.idm, DT)
    # a (1 - (v / v0)^10): 1.5 m/s^2 at 5 of 10 m/s (1 - 2^-10), 0 at the target.
    np.testing.assert_allclose(v, [5.0 + DT * 1.5 * (1 - 0.5 ** 10), 10.0])
    close = _Leaders(np.array([3.0]), np.zeros(1), np.zeros(1))
    _, v = idm_step(np.zeros(1), np.array([10.0]), close, np.array([10.0]), cfg.idm, DT)
    assert v[0] == pytest.approx(10.0 - DT * 3.0)  # clipped at -b


def _proposals(xy, heading, speed, accel=None, arclength=None):
    """Proposals from centre positions [P, S, 2], headings and speeds [P, S]."""
    P, S = speed.shape
    accel = np.zeros((P, S)) if accel is None else accel
    states = np.concatenate([xy, heading[..., None], speed[..., None]], -1)
    bicycle = rear_axle_from_centre(states, accel, np.zeros((P, S)), L)
    return Proposals(states=states, bicycle=bicycle, controls=bicycle[:, 1:, 4:6], reference=bicycle[..., :3],
                     offsets=np.zeros(P), target_speeds=np.full(P, 10.0), path=np.zeros(P, int),
                     arclength=xy[..., 0] if arclength is None else arclength)


def _straight(speeds, S=H + 1, y=0.0):
    """Proposals along +x from x = 0 at constant speeds [P]."""
    speeds = np.asarray(speeds, float)
    x = speeds[:, None] * np.arange(S)[None] * DT
    xy = np.stack([x, np.full_like(x, y)], -1)
    return _proposals(xy, np.zeros_like(x), np.repeat(speeds[:, None], S, 1))


def _areas(P, S=H + 1, **flags):
    base = {k: np.zeros((P, S), bool) for k in ("multiple_lanes", "off_drivable", "oncoming", "intersection")}
    for k, v in flags.items():
        base[k] = v
    return BoxAreas(**base)


def _agent(xy_now, velocity, heading=0.0, steps=H + 9):
    """One agent, one mode, at constant velocity."""
    t = np.arange(1, steps + 1)[:, None] * DT
    traj = (np.asarray(xy_now, float) + np.asarray(velocity, float) * t)[None, None]
    return Forecast(traj=traj, probs=np.ones((1, 1)), heading=np.full((1, 1, steps), heading), size=np.array([EGO]),
                    now=np.array([xy_now], float), velocity=np.broadcast_to(np.asarray(velocity, float),
                                                                            (1, 1, steps, 2)).copy(), ids=np.array([1]))


def _none():
    return Forecast(traj=np.zeros((0, 1, H + 9, 2)), probs=np.zeros((0, 1)), heading=np.zeros((0, 1, H + 9)),
                    size=np.zeros((0, 2)), now=np.zeros((0, 2)), velocity=np.zeros((0, 1, H + 9, 2)),
                    ids=np.zeros(0, int))


def test_no_at_fault_collision_term():
    # A stopped car 30 m ahead: at 10 m/s the ego reaches it (STOPPED_TRACK, at fault); at 5 m/s it does not.
    scores = score_proposals(_straight([10.0, 5.0]), _agent([30.0, 0.0], [0.0, 0.0]), _areas(2), EGO, DT)
    np.testing.assert_array_equal(scores.no_at_fault_collision, [0.0, 1.0])
    assert scores.total[0] == 0.0 and 0 < scores.collision_step[0] < H and np.isinf(scores.collision_step[1])
    # A faster car from behind runs into the ego's back: ACTIVE_REAR, never at fault.
    rear = score_proposals(_straight([5.0]), _agent([-7.0, 0.0], [12.0, 0.0]), _areas(1), EGO, DT)
    assert rear.no_at_fault_collision[0] == 1.0
    # A car alongside drifting into the ego: lateral, at fault only while the ego is in several lanes.
    side = _agent([-1.0, 3.0], [10.0, -1.0])
    assert score_proposals(_straight([10.0]), side, _areas(1), EGO, DT).no_at_fault_collision[0] == 1.0
    straddling = _areas(1, multiple_lanes=np.ones((1, H + 1), bool))
    assert score_proposals(_straight([10.0]), side, straddling, EGO, DT).no_at_fault_collision[0] == 0.0


def test_drivable_area_and_driving_direction_terms():
    off = np.zeros((3, H + 1), bool)
    off[1, 20] = True
    scores = score_proposals(_straight([10.0, 10.0, 10.0]), _none(), _areas(3, off_drivable=off), EGO, DT)
    np.testing.assert_array_equal(scores.drivable_area, [1.0, 0.0, 1.0])
    # Centre off the route for 1 m, 3 m and 7 m of one stretch at 10 m/s (1 m a step).
    oncoming = np.zeros((3, H + 1), bool)
    oncoming[0, 5:6], oncoming[1, 5:8], oncoming[2, 5:12] = True, True, True
    scores = score_proposals(_straight([10.0, 10.0, 10.0]), _none(), _areas(3, oncoming=oncoming), EGO, DT)
    np.testing.assert_array_equal(scores.driving_direction, [1.0, 0.5, 0.0])


def test_progress_term_is_relative_to_the_best_passing_proposal():
    scores = score_proposals(_straight([5.0, 10.0]), _none(), _areas(2), EGO, DT)
    np.testing.assert_allclose(scores.progress, [0.5, 1.0])
    off = np.zeros((2, H + 1), bool)
    off[1] = True  # the fast one leaves the road: the slow one is now the best
    scores = score_proposals(_straight([5.0, 10.0]), _none(), _areas(2, off_drivable=off), EGO, DT)
    np.testing.assert_allclose(scores.progress, [1.0, 0.0])
    standing = score_proposals(_straight([0.0, 0.0]), _none(), _areas(2), EGO, DT)
    np.testing.assert_allclose(standing.progress, [1.0, 1.0])  # below 0.1 m of progress: all 1


def test_ttc_term_counts_agents_ahead_and_beside_only_while_exposed():
    # A car 12 m ahead (gap 7 m) driving 6 m/s slower: the 0.9 s projection overlaps before any contact.
    ahead = score_proposals(_straight([14.0], S=6), _agent([12.0, 0.0], [8.0, 0.0]), _areas(1, S=6), EGO, DT)
    assert ahead.ttc[0] == 0.0 and ahead.no_at_fault_collision[0] == 1.0
    far = score_proposals(_straight([14.0], S=6), _agent([40.0, 0.0], [8.0, 0.0]), _areas(1, S=6), EGO, DT)
    assert far.ttc[0] == 1.0
    # A car beside, moving in: 60 degrees off the heading from the rear axle, counted only while the
    # ego is in several lanes at once.
    beside = _agent([-1.5, 2.6], [0.0, -1.0])
    alone = score_proposals(_straight([2.0], S=6), beside, _areas(1, S=6), EGO, DT)
    assert alone.ttc[0] == 1.0 and alone.no_at_fault_collision[0] == 1.0
    exposed = _areas(1, S=6, multiple_lanes=np.ones((1, 6), bool))
    assert score_proposals(_straight([2.0], S=6), beside, exposed, EGO, DT).ttc[0] == 0.0


def test_comfort_term_and_the_published_weights():
    accel = np.zeros((2, H + 1))
    accel[1, 10:] = -4.0  # a braking step: nuPlan's filter reads -4.375, below the -4.05 bound
    speed = np.maximum(10.0 + np.cumsum(accel, 1) * DT, 0.0)
    x = np.cumsum(speed, 1) * DT
    props = _proposals(np.stack([x, np.zeros_like(x)], -1), np.zeros_like(x), speed, accel)
    scores = score_proposals(props, _none(), _areas(2), EGO, DT)
    np.testing.assert_array_equal(scores.comfort, [1.0, 0.0])
    expected = (WEIGHT_PROGRESS * scores.progress + WEIGHT_TTC * scores.ttc + WEIGHT_COMFORT * scores.comfort) / 12.0
    np.testing.assert_allclose(scores.total, expected)
    assert (WEIGHT_PROGRESS, WEIGHT_TTC, WEIGHT_COMFORT) == (5.0, 5.0, 2.0) and choose_proposal(scores) == 0


def test_emergency_brake_triggers_below_two_seconds_to_an_at_fault_collision():
    params = PdmConfig().emergency_brake
    scores = score_proposals(_straight([4.0, 4.0]), _agent([8.0, 0.0], [0.0, 0.0]), _areas(2), EGO, DT)
    step = scores.collision_step[0]  # the gap of 3 m closes at 4 m/s in 0.8 s
    assert step * DT == pytest.approx(0.8)
    assert needs_emergency_brake(scores, 0, 4.0, params, DT)
    assert not needs_emergency_brake(scores, 0, 6.0, params, DT)  # published: only at up to 5 m/s
    later = replace(scores, collision_step=np.full(2, 21.0))
    assert not needs_emergency_brake(later, 0, 4.0, params, DT)
    assert needs_emergency_brake(replace(scores, collision_step=np.full(2, 20.0)), 0, 4.0, params, DT)
    # Re-planned every step, as the policy drives it: the ego stops from 4 m/s within 1.5 s.
    state, applied = np.array([0.0, 0.0, 0.0, 4.0, 0.0, 0.0]), []
    for _ in range(15):
        state = brake_states(state, PdmConfig(), DT, L, np.pi / 4)[1]
        applied.append(state[4])
    assert applied[0] < -1.0 and state[3] < 0.05 and min(applied) >= params.min_accel


def test_kinks_are_rounded_and_smooth_curves_kept():
    s = np.arange(0.0, 40.0, 1.0)
    kinked = np.concatenate([np.stack([s, 0 * s], 1), np.stack([39.0 + s[1:] * np.cos(1.0), s[1:] * np.sin(1.0)], 1)])
    rounded = round_kinks(kinked)
    seg = np.diff(rounded, axis=0)
    turn = np.abs(np.diff(np.arctan2(seg[:, 1], seg[:, 0])))
    assert turn.max() < 0.15 and np.allclose(rounded[:15], kinked[:15])
    angle = np.arange(0.0, 1.5, 1.0 / 9.0)  # highway-env's tightest lane: a 9 m circle, 1 m steps
    circle = np.stack([9.0 * np.sin(angle), 9.0 * (1 - np.cos(angle))], 1)
    np.testing.assert_array_equal(round_kinks(circle), circle)


def test_the_block_search_finds_the_nearest_segment_bitwise():
    # A line that comes back near itself (a hairpin), points on, beside and far off it, whole and windowed.
    rng = np.random.default_rng(0)
    angle = np.linspace(0.0, 1.9 * np.pi, 120)
    pts = np.stack([20.0 * np.sin(angle) + 0.05 * np.arange(120), 8.0 * (1 - np.cos(angle))], 1)
    line = CentreLine.build(pts, np.full(120, 10.0), extension=0.0, rounded=False)
    near = line.points[:: 3] + rng.normal(0.0, 0.5, (40, 2))
    blocks = SegmentBlocks.of(line.points)
    for xy, (lo, hi) in [(near, (0, 119)), (near[10:30], (30, 90)), (rng.uniform(-40.0, 40.0, (150, 2)), (0, 119)),
                         (near, (13, 61)), (near, (40, 44)), (near, (0, 9))]:
        i, frac = blocks.nearest(xy, lo, hi)
        j, ref = nearest_segment(line.points[lo:hi + 1], xy)
        np.testing.assert_array_equal(i, lo + j)
        np.testing.assert_array_equal(frac, ref)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="speed_fractions"):
        PdmConfig(speed_fractions=(0.0, 1.0))
    with pytest.raises(ValueError, match="drivable_tolerance_m"):
        PdmConfig(drivable_tolerance_m=-0.1)


def test_learned_forecasts_are_completed_with_constant_velocity_ones_by_id():
    scene = {"ego": 0, "agent_pos": np.array([[[0.0, 4.0]], [[35.0, 4.0]]]), "agent_heading": np.zeros((2, 1)),
             "agent_size": np.array([EGO, EGO]), "agent_id": np.array([0, 1])}
    traj = (np.array([35.0, 4.0]) + np.array([1.0, 0.0]) * np.arange(1, 41)[:, None] * DT)[None, None]
    prediction = Prediction(traj=np.concatenate([np.zeros_like(traj), traj]), probs=np.ones((2, 1)),
                            predicted=np.array([True, True]))
    cv = Forecast.from_prediction(prediction, scene, 40, DT)  # agent id 1
    far = replace(cv, ids=np.array([7]), now=cv.now + 80.0, traj=cv.traj + 80.0)
    both_cv = Forecast(**{k: np.concatenate([getattr(cv, k), getattr(far, k)]) for k in
                          ("traj", "probs", "heading", "size", "now", "velocity", "ids")})
    learned = replace(cv, traj=np.concatenate([cv.traj, cv.traj + 1.0], axis=1), probs=np.array([[0.6, 0.4]]),
                      heading=np.concatenate([cv.heading] * 2, axis=1), velocity=np.concatenate([cv.velocity] * 2, 1))
    merged = learned.merged_with(both_cv)
    assert merged.ids.tolist() == [1, 7] and merged.traj.shape == (2, 2, 40, 2)
    np.testing.assert_allclose(merged.probs, [[0.6, 0.4], [1.0, 0.0]])
    np.testing.assert_allclose(merged.traj[1, 0], far.traj[0, 0])


def _road_plan(agent_xy, speed=15.0, config=PdmConfig()):
    """One PDM step on a real highway-env road: 3 straight lanes along x, 4 m wide, the ego in lane 1."""
    from highway_env.road.road import RoadNetwork

    from sim.loop.policies.pdm_closed.ego_areas import LaneStrips
    from sim.loop.policies.pdm_closed.proposals import simulate_proposals
    from sim.scene.lanes import LaneMap

    network = RoadNetwork.straight_road_network(lanes=3, length=400.0)
    lane = network.get_lane(("0", "1", 1))
    xs = np.arange(0.0, 300.0, 1.0)
    line = CentreLine.build(np.array([lane.position(x, 0.0) for x in xs]), np.full(len(xs), 20.0))
    forecast = _agent(agent_xy, [0.0, 0.0])
    state0 = np.array([50.0, 4.0, 0.0, speed])
    proposals = simulate_proposals(state0, np.zeros(2), line, forecast, config, EGO, np.pi / 4, DT)
    strips = LaneStrips.from_lane_map(LaneMap(network), 1.0, 0.0)
    st = proposals.states
    from motion.boxes import box_corners

    areas = strips.box_areas(box_corners(st[..., :2], st[..., 2], *EGO), st[..., :2], st[..., 2],
                             proposals.bicycle[..., :2], strips.codes_of_roads((("0", "1", 1),)))
    scores = score_proposals(proposals, forecast, areas, EGO, DT)
    return proposals, scores, choose_proposal(scores)


def test_proposals_brake_behind_a_stopped_car_and_run_free_on_an_empty_road():
    proposals, scores, best = _road_plan([95.0, 4.0])
    assert scores.no_at_fault_collision[best] == 1.0 and scores.total[best] > 0
    assert proposals.states[best, -1, 3] < proposals.states[best, 0, 3]  # it slows down
    gap = 95.0 - proposals.states[best, :, 0] - EGO[0]
    assert gap.min() > 1.0
    proposals, scores, best = _road_plan([350.0, 12.0])
    assert (proposals.offsets[best], proposals.target_speeds[best]) == (0.0, 20.0)  # the centre line, fastest
    assert proposals.controls[best, 0, 0] > 0 and scores.total[best] == pytest.approx(1.0)
    # The +-1 m paths stay on the three-lane road (in two lanes at once); the box stays in one lane on the centre line.
    assert scores.drivable_area.min() == 1.0


@pytest.mark.slow
def test_policy_stops_behind_a_stopped_car_in_highway_env():
    from highway_env.vehicle.kinematics import Vehicle

    from scenarios import get_scenario
    from sim.loop.policies.pdm_closed.policy import PdmClosedPolicy
    from tests.sim.loop import policy_driver

    scenario = get_scenario("highway")
    scenario = replace(scenario, traffic=replace(scenario.traffic, vehicles_count=1))
    policy = PdmClosedPolicy()
    env_holder = {}
    original_start = policy_driver.start

    def start_with_car(scen, seed, pol):
        env = original_start(scen, seed, pol)
        lane = env.ego.lane
        s, _ = lane.local_coordinates(env.ego.position)
        car = Vehicle(env.road, lane.position(s + 100.0, 0.0), heading=lane.heading_at(s + 100.0), speed=0.0)
        env.road.vehicles.append(car)
        env_holder["car"] = car
        env.step(np.zeros(2))  # the stopped car enters the history
        return env

    policy_driver.start = start_with_car
    try:
        result = policy_driver.drive(scenario, 100000, policy, 90)
    finally:
        policy_driver.start = original_start
    car, ego = env_holder["car"], result.env.ego
    assert not result.crashed and ego.on_road
    assert ego.speed < 1.0
    gap = np.linalg.norm(car.position - ego.position) - 0.5 * (car.LENGTH + ego.LENGTH)
    # The proposals' IDM brings its reference to rest at the published 1 m minimum gap; the tracker
    # on the lagged bicycle (0.2 s on the acceleration) runs past it: 0.8 m here, a 0.2 m gap at rest.
    assert 0.1 < gap < 15.0
    assert min(d.control[0] for d in result.decisions) < -1.0  # it braked
    assert all(d.plan_states.shape == (30, 4) and d.prediction.traj.shape[2] == 30 for d in result.decisions)
