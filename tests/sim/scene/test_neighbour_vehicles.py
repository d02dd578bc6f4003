"""sim/scene/neighbour_vehicles.py and constant_speed_prediction.py: highway-env's answers, computed cheaper."""
import numpy as np
import pytest
from highway_env.vehicle.kinematics import Vehicle

from scenarios import get_scenario
from sim.scene.env import SceneEnv
from sim.scene.neighbour_vehicles import reach_box


def _scene(name, seed, steps=30):
    env = SceneEnv(get_scenario(name), seed)
    env.reset()
    env.make_ego_idm()
    for _ in range(steps):
        env.step(None)
    return env


@pytest.mark.parametrize("name, connected", [("roundabout-dense", True), ("intersection-dense", True),
                                              ("merge", True), ("highway-cutin", False)])
def test_neighbour_search_returns_highway_envs_pair(name, connected):
    """On roads that search the connected lane segments (the v1 scenes) and on one that does not."""
    env = _scene(name, seed=4)
    road = env.road
    assert road.neighbour_vehicles_connected_lanes == connected
    lanes = [(a, b, i) for a, to in road.network.graph.items() for b, ls in to.items() for i in range(len(ls))]
    checked = 0
    for vehicle in road.vehicles:
        for index in [None] + lanes:  # the vehicle's own lane, then every lane it could be projected on
            assert road.neighbour_vehicles(vehicle, index) == type(road).neighbour_vehicles(road, vehicle, index)
            checked += 1
    assert checked > 100


def test_reach_box_holds_every_position_on_the_lane():
    env = _scene("roundabout", seed=1, steps=0)
    rng = np.random.default_rng(2)
    for lane in env.road.network.lanes_list():
        box = reach_box(lane)
        for s, r in zip(rng.uniform(-5.0, lane.length + 5.0, 200), rng.uniform(-1.0, 1.0, 200) * (lane.width / 2 + 1.0)):
            point = lane.position(s, r)
            if lane.on_lane(point, *lane.local_coordinates(point), margin=1.0):
                assert box[0] <= point[0] <= box[2] and box[1] <= point[1] <= box[3]


def test_ego_prediction_is_highway_envs_and_leaves_the_road_alone():
    env = _scene("intersection-dense", seed=3)
    env.make_ego_controlled()
    env.step(env.control_bounds().to_normalised(1.0, 0.05))
    ego, road = env.ego, env.road
    times = np.arange(0.25, 3.0, 0.25)
    positions, headings = ego.predict_trajectory_constant_speed(times)
    expected_positions, expected_headings = Vehicle.predict_trajectory_constant_speed(ego, times)
    assert np.array_equal(np.asarray(positions), np.asarray(expected_positions))
    assert headings == expected_headings
    assert env.ego is ego and ego.road is road and ego in road.vehicles
