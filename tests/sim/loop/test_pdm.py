"""PDM-Closed: braking behind a stopped car, a lateral offset, mode probabilities, learned forecasts
completed by id, the policy in highway-env."""
from dataclasses import replace

import numpy as np
import pytest
from highway_env.road.road import RoadNetwork
from highway_env.vehicle.kinematics import Vehicle

from predictor.prediction import Prediction
from scenarios import get_scenario
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.config import PdmConfig
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.policy import PdmClosedPolicy
from sim.loop.policies.pdm_closed.proposals import simulate_proposals
from sim.loop.policies.pdm_closed.scorer import choose_proposal, score_proposals
from sim.rules.drivable_area import DrivableArea
from tests.sim.loop.policy_driver import drive

DT = 0.1
EGO = (5.0, 2.0)
STEER = (-np.pi / 4, np.pi / 4)


def _road():
    """A real highway-env road: 3 straight lanes along x, 4 m wide (lane 1's centre at y = 4)."""
    return RoadNetwork.straight_road_network(lanes=3, length=1000.0)


def _forecast(xy_now, velocity, horizon=40):
    """One agent [1 agent, 1 mode] at constant velocity, built like the policy builds it."""
    t = np.arange(1, horizon + 1)[:, None] * DT
    traj = (np.asarray(xy_now) + np.asarray(velocity) * t)[None, None]
    scene = {"ego": 0, "agent_pos": np.array([[[0.0, 4.0]], [xy_now]]), "agent_heading": np.zeros((2, 1)),
             "agent_size": np.array([EGO, EGO]), "agent_id": np.array([0, 1])}
    prediction = Prediction(traj=np.concatenate([np.zeros_like(traj), traj]), probs=np.ones((2, 1)),
                            predicted=np.array([True, True]))
    return Forecast.from_prediction(prediction, scene, horizon, DT)


def _plan(forecast, speed=15.0, config=PdmConfig()):
    network = _road()
    lane = network.get_lane(("0", "1", 1))
    xs = np.arange(0.0, 300.0, 1.0)
    line = CentreLine.build(np.array([lane.position(x, 0.0) for x in xs]), np.full(len(xs), 20.0))
    state0 = np.array([0.0, 4.0, 0.0, speed])
    proposals = simulate_proposals(state0, line, forecast, config, EGO, STEER, DT)
    scores = score_proposals(proposals, forecast, line, DrivableArea.from_network(network, 1.0, 0.25), EGO, DT)
    return proposals, scores, choose_proposal(scores, proposals)


def test_brakes_behind_a_stopped_car_in_its_lane():
    proposals, scores, best = _plan(_forecast([35.0, 4.0], [0.0, 0.0]))
    assert proposals.offsets[best] == 0.0 or scores.no_at_fault_collision[best] == 1.0
    assert proposals.controls[best, 0, 0] < -0.5  # brakes now
    assert scores.no_at_fault_collision[best] == 1.0
    gap = 35.0 - proposals.states[best, :, 0] - EGO[0]
    assert gap.min() > 0.5 and proposals.states[best, -1, 3] < 4.0
    # Free road: the fastest proposal on the centre line, no braking.
    proposals, scores, best = _plan(_forecast([300.0, 12.0], [0.0, 0.0]))
    assert (proposals.offsets[best], proposals.target_speeds[best]) == (0.0, 20.0)
    assert proposals.controls[best, 0, 0] > 0


def test_picks_a_lateral_offset_past_a_car_that_pokes_into_the_lane():
    # A stopped car 1.5 m off the lane centre, towards +y: on the centre line and shifted towards it
    # the ego's corridor holds the car, so IDM stops behind it; shifted 1 m away (-y) it passes. 50 m
    # ahead at 15 m/s: braking at the closed loop's -4 m/s^2 bound to pass a car 40 m ahead fails the
    # longitudinal-jerk check.
    proposals, scores, best = _plan(_forecast([50.0, 5.5], [0.0, 0.0]))
    fastest = proposals.target_speeds == 20.0
    final_speed = {o: proposals.states[(proposals.offsets == o) & fastest][0, -1, 3] for o in (-1.0, 0.0, 1.0)}
    assert final_speed[0.0] < 5.0 and final_speed[1.0] < 5.0 and final_speed[-1.0] > 2.0 * final_speed[0.0]
    assert proposals.offsets[best] == -1.0 and proposals.target_speeds[best] > 10.0
    assert scores.total[best] > scores.total[(proposals.offsets == 0.0) & fastest][0]
    assert scores.no_at_fault_collision[best] == 1.0 and scores.drivable_area[best] == 1.0


def test_mode_probabilities_weigh_the_collision_multiplier():
    one = _forecast([35.0, 4.0], [0.0, 0.0])
    two = Forecast(traj=np.concatenate([one.traj, one.traj + [0.0, 12.0]], axis=1), probs=np.array([[0.3, 0.7]]),
                   heading=np.concatenate([one.heading] * 2, axis=1), size=one.size, now=one.now,
                   velocity=np.concatenate([one.velocity] * 2, axis=1), ids=one.ids)
    proposals, scores, _ = _plan(two)
    fastest_centre = np.flatnonzero((proposals.offsets == 0.0) & (proposals.target_speeds == 20.0))[0]
    assert scores.no_at_fault_collision[fastest_centre] == pytest.approx(0.7)


def test_policy_stops_behind_a_stopped_car_in_highway_env():
    scenario = get_scenario("highway")
    scenario = replace(scenario, traffic=replace(scenario.traffic, vehicles_count=1))
    policy = PdmClosedPolicy()
    from tests.sim.loop import policy_driver

    env_holder = {}
    original_start = policy_driver.start

    def start_with_car(scen, seed, pol):
        env = original_start(scen, seed, pol)
        ego = env.ego
        lane = ego.lane
        s, _ = lane.local_coordinates(ego.position)
        car = Vehicle(env.road, lane.position(s + 100.0, 0.0), heading=lane.heading_at(s + 100.0), speed=0.0)
        env.road.vehicles.append(car)
        env_holder["car"] = car
        env.step(np.zeros(2))  # the stopped car enters the history
        return env

    policy_driver.start = start_with_car
    try:
        result = drive(scenario, 100000, policy, 90)
    finally:
        policy_driver.start = original_start
    car, ego = env_holder["car"], result.env.ego
    assert not result.crashed and ego.on_road
    assert ego.speed < 1.0
    gap = np.linalg.norm(car.position - ego.position) - 0.5 * (car.LENGTH + ego.LENGTH)
    assert 0.3 < gap < 15.0
    assert min(d.control[0] for d in result.decisions) < -1.0  # it braked
    assert all(d.plan_states.shape == (30, 4) and d.prediction.traj.shape[2] == 30 for d in result.decisions)


def test_bad_config_names_the_field():
    with pytest.raises(ValueError, match="speed_fractions"):
        PdmConfig(speed_fractions=(0.0, 1.0))


def test_learned_forecasts_are_completed_with_constant_velocity_ones_by_id():
    cv = _forecast([35.0, 4.0], [1.0, 0.0])  # agent id 1
    far = replace(cv, ids=np.array([7]), now=cv.now + 80.0, traj=cv.traj + 80.0)
    both_cv = Forecast(**{k: np.concatenate([getattr(cv, k), getattr(far, k)]) for k in
                          ("traj", "probs", "heading", "size", "now", "velocity", "ids")})
    learned = replace(cv, traj=np.concatenate([cv.traj, cv.traj + 1.0], axis=1), probs=np.array([[0.6, 0.4]]),
                      heading=np.concatenate([cv.heading] * 2, axis=1), velocity=np.concatenate([cv.velocity] * 2, 1))
    merged = learned.merged_with(both_cv)
    assert merged.ids.tolist() == [1, 7] and merged.traj.shape == (2, 2, 40, 2)
    np.testing.assert_allclose(merged.probs, [[0.6, 0.4], [1.0, 0.0]])
    np.testing.assert_allclose(merged.traj[1, 0], far.traj[0, 0])
