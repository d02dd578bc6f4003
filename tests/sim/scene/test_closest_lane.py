"""sim/scene/closest_lane.py: the pruned closest-lane lookup answers exactly as highway-env's loop."""
import copy

import numpy as np
import pytest

from scenarios import get_scenario
from sim.scene.closest_lane import LOOKUP_ATTR, ClosestLaneLookup, lane_box
from sim.scene.env import SceneEnv
from sim.loop.policies.oracle import fork_env

def _network(name, seed=3):
    env = SceneEnv(get_scenario(name), seed)
    env.reset()
    return env, env.road.network

def _probe_positions(network, rng):
    """Positions around every lane: before, along and past it, at and across its edges, jittered."""
    points = [lane.position(s, r) for lane in network.lanes_list()
              for s in np.linspace(-15.0, lane.length + 15.0, 13) for r in (-5.0, -2.0, 0.0, 2.0, 5.0)]
    return np.asarray(points) + rng.normal(0.0, 0.3, (len(points), 2))

@pytest.mark.parametrize("name", ["roundabout", "intersection", "merge"])
def test_lookup_returns_highway_envs_lane_everywhere(name):
    _, network = _network(name)
    lookup = ClosestLaneLookup(network)
    original = type(network).get_closest_lane_index
    rng = np.random.default_rng(0)
    for position in _probe_positions(network, rng):
        for heading in (None, float(rng.uniform(-np.pi, np.pi))):
            assert lookup.closest(position, heading) == original(network, position, heading)

@pytest.mark.parametrize("name", ["roundabout", "intersection"])
def test_box_bounds_the_lane_distance_from_below(name):
    """The box distance never exceeds highway-env's distance (what makes the pruning exact)."""
    _, network = _network(name)
    lookup = ClosestLaneLookup(network)
    lookup.closest(np.zeros(2))  # builds the boxes
    rng = np.random.default_rng(1)
    for position in _probe_positions(network, rng):
        bounds = lookup.lower_bounds(position)
        distances = [lane.distance(position) for lane in lookup.lanes]
        assert np.all(bounds <= np.asarray(distances))

def test_arc_box_holds_the_arc():
    _, network = _network("roundabout")
    for lane in network.lanes_list():
        x0, y0, x1, y1 = lane_box(lane)
        curve = np.asarray([lane.position(s, 0.0) for s in np.linspace(0.0, lane.length, 50)])
        assert np.all(curve >= np.array([x0, y0]) - 1e-9) and np.all(curve <= np.array([x1, y1]) + 1e-9)

def test_scene_networks_use_the_lookup_and_copies_carry_their_own():
    env, network = _network("roundabout")
    assert isinstance(getattr(network, LOOKUP_ATTR), ClosestLaneLookup)
    position = network.lanes_list()[5].position(3.0, 0.5)
    assert network.get_closest_lane_index(position, 0.3) == type(network).get_closest_lane_index(network, position, 0.3)
    twin = copy.deepcopy(network)
    assert getattr(twin, LOOKUP_ATTR).network is twin
    assert twin.get_closest_lane_index(position, 0.3) == network.get_closest_lane_index(position, 0.3)
    assert fork_env(env).road.network is network  # the oracle's fork shares the network and its lookup

def test_non_finite_input_goes_to_highway_env():
    _, network = _network("roundabout")
    lookup = ClosestLaneLookup(network)
    assert lookup.closest(np.array([np.nan, 0.0]), 0.0) is None
    assert lookup.closest(np.zeros(2), float("nan")) is None
