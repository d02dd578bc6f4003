"""sim/scene/priority_rule.py: highway-env's junction yielding, each vehicle predicted once a check."""
import numpy as np
from highway_env.road.regulation import RegulatedRoad

from scenarios import get_scenario
from sim.scene.env import SceneEnv
from sim.scene.priority_rule import conflict_possible


def _pair(name, seed):
    envs = [SceneEnv(get_scenario(name), seed, pruned_queries=pruned) for pruned in (False, True)]
    for env in envs:
        env.reset()
        env.make_ego_idm()
    return envs


def _state(env):
    return [(tuple(v.position), v.heading, v.speed, getattr(v, "is_yielding", False), getattr(v, "target_speed", None))
            for v in env.road.vehicles]


def test_scenes_step_the_same_with_highway_envs_queries_and_the_pruned_ones():
    """Dense intersection traffic, which yields often: every vehicle's state and yielding flag the same
    at every step, the controlled ego included."""
    plain, pruned = _pair("intersection-dense", seed=11)
    assert isinstance(pruned.road, RegulatedRoad) and "enforce_road_rules" in vars(pruned.road)
    assert "enforce_road_rules" not in vars(plain.road)
    yielded = 0
    for step in range(90):
        if step == 30:
            for env in (plain, pruned):
                env.make_ego_controlled()
        action = None if step < 30 else plain.control_bounds().to_normalised(0.5, 0.02)
        plain.step(action)
        pruned.step(action)
        assert _state(plain) == _state(pruned)
        yielded += sum(getattr(v, "is_yielding", False) for v in pruned.road.vehicles)
    assert yielded > 0  # the rule made someone yield, so the comparison covered it


def test_conflict_possible_is_highway_envs_on_the_same_vehicles():
    env, _ = _pair("intersection-dense", seed=5)
    for _ in range(20):
        env.step(None)
    vehicles = env.road.vehicles
    times = np.arange(0.25, 3.0, 0.25)
    predictions = [v.predict_trajectory_constant_speed(times) for v in vehicles]
    for i in range(len(vehicles)):
        for j in range(i + 1, len(vehicles)):
            assert (conflict_possible(vehicles[i], vehicles[j], predictions[i], predictions[j])
                    == bool(RegulatedRoad.is_conflict_possible(vehicles[i], vehicles[j])))  # highway-env: None for no
