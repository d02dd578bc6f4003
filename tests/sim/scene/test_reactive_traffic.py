"""Reactive traffic: IDM along a vehicle's route, braking for anything in its path (the ego included).

Cheap cases on a hand-built highway-env road (straight lanes, no env): the leader found along the
corridor, its gap and speed along the path, IDM on them against a value computed by hand, other
vehicles' projected footprints, the traffic-mode checks of the CLI, the run directory and the
dataset manifest. Slow cases run real scenes: a stopped ego inside the intersection's conflict area
is not hit, default traffic is left as it was, a seed's reactive rollout is deterministic.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from highway_env.road.lane import StraightLane
from highway_env.road.road import Road, RoadNetwork
from highway_env.vehicle.behavior import IDMVehicle
from highway_env.vehicle.kinematics import Vehicle

from sim.errors import ArgumentError, RunDirectoryError
from sim.scene.reactive_traffic import (COMMAND_ATTR, ReactiveTraffic, ReactiveTrafficConfig, ReactiveVehicle,
                                        make_reactive, reactive_command)
from sim.scene.traffic_mode import check_traffic_mode

#: The follower's front bumper is at x = 12.5 (centre 10, length 5); corridor pieces are 1 m.
FOLLOWER_X = 10.0
FRONT_X = FOLLOWER_X + 2.5


def _road() -> Road:
    """Two straight lanes in a row along x (0 -> 100 -> 200) and a crossing lane along y at x = 50."""
    net = RoadNetwork()
    net.add_lane("a", "b", StraightLane([0.0, 0.0], [100.0, 0.0]))
    net.add_lane("b", "c", StraightLane([100.0, 0.0], [200.0, 0.0]))
    net.add_lane("x", "y", StraightLane([50.0, -60.0], [50.0, 60.0]))
    return Road(network=net, np_random=np.random.RandomState(0))


def _follower(road: Road, speed: float = 10.0) -> IDMVehicle:
    v = IDMVehicle(road, [FOLLOWER_X, 0.0], heading=0.0, speed=speed, target_speed=20.0)
    road.vehicles.append(v)
    assert make_reactive(v)
    return v


def _leader_of(road: Road, vehicle) -> tuple[float, float] | None:
    """(gap, speed along the path) the follower brakes for, read back through its command."""
    traffic = ReactiveTraffic(road)
    captured = {}
    import sim.scene.reactive_traffic as rt

    original = rt.reactive_command

    def spy(v, leader, config):
        if v is vehicle:
            captured["leader"] = leader
        return original(v, leader, config)

    rt.reactive_command = spy
    try:
        traffic.plan()
    finally:
        rt.reactive_command = original
    assert getattr(vehicle, COMMAND_ATTR) is not None
    return captured["leader"]


def test_idm_on_a_stopped_leader_matches_the_hand_computed_value():
    # highway-env's IDMVehicle: a_max 3, b 5, s0 = 10 - 5 = 5 m bumper to bumper, T 1.5 s, delta 4.
    # v 10, v0 20, gap 30, leader stopped: s* = 5 + 15 + 10 * 10 / (2 sqrt(15)) = 32.910;
    # a = 3 (1 - 0.5^4 - (32.910 / 30)^2) = -0.7978.
    road = _road()
    v = _follower(road)
    assert reactive_command(v, (30.0, 0.0), ReactiveTrafficConfig()) == pytest.approx(-0.7978, abs=1e-3)
    # Free road: 3 (1 - 0.5^4) = 2.8125.
    assert reactive_command(v, None, ReactiveTrafficConfig()) == pytest.approx(2.8125, abs=1e-9)


def test_a_stopped_car_ahead_is_the_leader_at_its_gap():
    road = _road()
    v = _follower(road)
    road.vehicles.append(Vehicle(road, [FRONT_X + 30.0 + 2.5, 0.0], heading=0.0, speed=0.0))
    gap, speed = _leader_of(road, v)
    assert 29.0 <= gap <= 30.0  # the corridor's 1 m pieces: at most one piece early
    assert speed == pytest.approx(0.0)


def test_the_leader_is_found_on_the_next_lane_of_the_route():
    road = _road()
    v = _follower(road, speed=15.0)
    v.position = np.array([90.0, 0.0])
    road.vehicles.append(Vehicle(road, [130.0, 0.0], heading=0.0, speed=4.0))
    gap, speed = _leader_of(road, v)
    assert 34.0 <= gap <= 35.0 and speed == pytest.approx(4.0)  # front 92.5, its rear 127.5


def test_a_car_across_the_path_is_a_leader_moving_at_about_zero_along_it():
    road = _road()
    v = _follower(road)
    road.vehicles.append(Vehicle(road, [50.0, 0.0], heading=math.pi / 2, speed=8.0))
    gap, speed = _leader_of(road, v)
    assert 50.0 - 1.0 - FRONT_X - 1.0 <= gap <= 50.0 - 1.0 - FRONT_X  # its side at x = 49
    assert abs(speed) < 1e-6


def test_a_crossing_reactive_car_is_braked_for_through_its_projected_footprint():
    """A car on the crossing lane 15 m short of the follower's lane, at 10 m/s: its box is out of the
    follower's corridor, but 1.5 s of its path (its TIME_WANTED) lies across it. As a reactive vehicle
    its projected footprint is an obstacle; as highway-env's own IDM vehicle it is not."""
    for reactive in (True, False):
        road = _road()
        v = _follower(road)
        crossing = IDMVehicle(road, [50.0, -15.0], heading=math.pi / 2, speed=10.0, target_speed=10.0)
        crossing.target_lane_index = crossing.lane_index = ("x", "y", 0)
        road.vehicles.append(crossing)
        if reactive:
            make_reactive(crossing)
        leader = _leader_of(road, v)
        if reactive:
            assert leader is not None and leader[0] < 50.0 - FRONT_X and abs(leader[1]) < 1e-6
        else:
            assert leader is None


def test_a_close_follower_projection_is_no_obstacle_ahead():
    """The car behind at 20 m/s projects 30 m ahead, through the follower and beyond its front: that
    is no leader of the follower."""
    road = _road()
    v = _follower(road)
    behind = IDMVehicle(road, [FOLLOWER_X - 8.0, 0.0], heading=0.0, speed=20.0, target_speed=20.0)
    road.vehicles.append(behind)
    make_reactive(behind)
    assert _leader_of(road, v) is None


def test_make_reactive_keeps_the_object_and_its_class_behaviour():
    road = _road()
    v = IDMVehicle(road, [5.0, 0.0], heading=0.0, speed=3.0, target_speed=9.0)
    v.DELTA = 3.7  # a randomised exponent stays
    assert make_reactive(v) and isinstance(v, ReactiveVehicle) and isinstance(v, IDMVehicle)
    assert v.DELTA == 3.7 and v.target_speed == 9.0
    assert not make_reactive(Vehicle(road, [0.0, 0.0]))  # only IDM vehicles follow routes


def test_the_reactive_command_replaces_highway_envs_acceleration():
    road = _road()
    v = _follower(road)
    road.vehicles.append(Vehicle(road, [30.0, 0.0], heading=math.pi / 2, speed=8.0))  # across its lane
    ReactiveTraffic(road)  # installs itself as the road's act
    road.act()
    # It brakes; highway-env's IDM, which sees no leader in its lane, would speed up at 2.81 m/s^2.
    assert v.action["acceleration"] == getattr(v, COMMAND_ATTR) < 0.0


def test_an_unknown_traffic_mode_names_the_field_and_the_choices():
    with pytest.raises(ArgumentError, match=r"--traffic 'fast' is not a traffic mode; use one of: default .*reactive"):
        check_traffic_mode("fast")
    import argparse

    from sim.cli import compare, generate, run

    def parse(module, argv):
        parser = argparse.ArgumentParser(prog="pioformer")
        module.add_arguments(parser)
        return parser.parse_args(argv)

    with pytest.raises(SystemExit):
        parse(run, ["--traffic", "fast"])
    assert parse(compare, ["--out", "x", "--traffic", "reactive"]).traffic == "reactive"
    assert parse(generate, []).traffic == "default"


def test_a_run_directory_of_another_traffic_mode_is_refused(tmp_path):
    from sim.loop.run_dir import EPISODES_FILE, check_run_traffic

    line = {"key": "roundabout__idm__seed100000", "scenario": "roundabout", "policy": "idm", "seed": 100000,
            "level": "moderate"}  # a line without "traffic" ran the default
    (tmp_path / EPISODES_FILE).write_text(json.dumps(line) + "\n")
    check_run_traffic(tmp_path, "default")
    with pytest.raises(RunDirectoryError, match=r"--traffic default, not --traffic reactive: give another --out"):
        check_run_traffic(tmp_path, "reactive")


def test_a_dataset_of_another_traffic_mode_is_refused(tmp_path, monkeypatch):
    import sim.data.dataset as dataset

    (tmp_path / "manifest.json").write_text("{}")
    monkeypatch.setattr(dataset, "read_manifest", lambda folder: {"traffic": "default"})
    dataset.check_dataset_traffic(tmp_path, "default")
    with pytest.raises(ArgumentError, match=r"traffic is 'default', but --traffic reactive was asked for"):
        dataset.check_dataset_traffic(tmp_path, "reactive")
    monkeypatch.setattr(dataset, "read_manifest", lambda folder: {})  # made before the mode existed
    with pytest.raises(ArgumentError, match="traffic is 'default'"):
        dataset.check_dataset_traffic(tmp_path, "reactive")
    dataset.check_dataset_traffic(tmp_path / "new", "reactive")  # no manifest yet: nothing to refuse


def test_the_report_says_which_traffic_ran():
    from sim.evaluation.report import _traffic_note

    assert "reactive (IDM along each vehicle's route" in _traffic_note([{"traffic": "reactive"}])
    assert _traffic_note([{}]) == " Background traffic: default (highway-env's own behaviour models)."


def test_default_shard_settings_are_those_of_before_the_mode():
    """A default-traffic generation keeps its shards' settings as they were, so existing shards resume."""
    from sim.data.dataset import GenerationSettings, _settings_dict

    assert "traffic" not in _settings_dict(GenerationSettings())
    assert _settings_dict(GenerationSettings(traffic="reactive"))["traffic"] == "reactive"
    with pytest.raises(ArgumentError):
        GenerationSettings(traffic="fast").validate()


# --------------------------------------------------------------------------- real scenes (slow)
#: The intersection-dense seed and the ego's place and heading for the stopped-ego case: at rest in
#: the junction's conflict area, from reset on, where highway-env's IDM hits it after 3.1 s. (Where a
#: car is already within its braking distance when the ego appears, 0.3-1.2 s after reset on other
#: seeds, no traffic can stop in time.)
STOPPED_EGO_SEED = 1
STOPPED_EGO_XY = (0.0, 2.0)
STOPPED_EGO_HEADING = math.pi / 2
STOPPED_EGO_STEPS = 40


def _stopped_ego_hit_step(traffic: str) -> int | None:
    from scenarios import get_scenario
    from sim.scene.env import SceneEnv

    env = SceneEnv(get_scenario("intersection-dense"), STOPPED_EGO_SEED, traffic=traffic)
    env.reset()
    env.make_ego_controlled()
    ego = env.ego
    ego.position, ego.heading, ego.speed = np.array(STOPPED_EGO_XY), STOPPED_EGO_HEADING, 0.0
    hold = env.control_bounds().to_normalised(0.0, 0.0)
    try:
        for step in range(STOPPED_EGO_STEPS):
            env.step(hold)
            assert env.ego.speed == 0.0
            if env.ego.crashed:
                return step
        return None
    finally:
        env.close()


@pytest.mark.slow
def test_a_stopped_ego_inside_the_junction_is_not_hit_by_reactive_traffic():
    assert _stopped_ego_hit_step("default") is not None  # highway-env's IDM drives into it
    assert _stopped_ego_hit_step("reactive") is None


def _rollout(name: str, seed: int, traffic: str, steps: int) -> np.ndarray:
    """[steps + 1, vehicles * 4] positions, speeds and headings of an all-IDM rollout."""
    from scenarios import get_scenario
    from sim.scene.env import SceneEnv

    env = SceneEnv(get_scenario(name), seed, traffic=traffic)
    env.reset()
    env.make_ego_idm()
    for _ in range(steps):
        env.step(None)
    h = env.history
    t, n = h.num_steps, h.num_vehicles
    env.close()
    return np.concatenate([h.pos[:t, :n].reshape(t, -1), h.speed[:t, :n], h.heading[:t, :n]], axis=1)


@pytest.mark.slow
def test_default_traffic_is_untouched_by_reactive_scenes_in_the_same_process():
    """Reactive vehicles are made by subclassing highway-env's classes: a default rollout after a
    reactive one (the intersection rewrites class constants) is bit-identical to one before it."""
    before = _rollout("intersection-dense", 100000, "default", 30)
    reactive = _rollout("intersection-dense", 100000, "reactive", 30)
    after = _rollout("intersection-dense", 100000, "default", 30)
    assert np.array_equal(before, after)
    assert not np.array_equal(before, reactive)


@pytest.mark.slow
def test_reactive_rollouts_are_deterministic_for_a_seed():
    assert np.array_equal(_rollout("roundabout-dense", 100001, "reactive", 30),
                          _rollout("roundabout-dense", 100001, "reactive", 30))
