"""sim/data/labels.py on hand-built situations and on real rollouts."""
from types import SimpleNamespace

import numpy as np
import pytest

from scenarios import get_scenario
from sim.scene.env import HistoryBuffer, SceneEnv
from sim.data.labels import DEFAULT_LABELS, MODERATE, SLIGHT, STRONG, LabelConfig, label_level, label_vehicle
from sim.scene.lanes import LaneMap

STEPS = 50
DT = 0.1


def _car(pos, heading, speed, yielding=False):
    return SimpleNamespace(position=np.asarray(pos, float), heading=float(heading), speed=float(speed),
                           LENGTH=5.0, WIDTH=2.0, on_road=True, crashed=False, is_yielding=yielding)


def _buffer(lanes, tracks):
    """tracks: {id: list over steps of (pos, heading, speed, lane_index, target_lane_index)}."""
    h = HistoryBuffer(steps=STEPS)
    for t in range(STEPS):
        vs, ids, codes, targets = [], [], [], []
        for vid, track in tracks.items():
            pos, heading, speed, lane, target = track[t][:5]
            vs.append(_car(pos, heading, speed, *(track[t][5:] or [])))
            ids.append(vid)
            codes.append(lanes.code[lane])
            targets.append(lanes.code[target])
        h.record(vs, ids, codes, targets, ego_id=0)
    return h


@pytest.fixture(scope="module")
def straight():
    from highway_env.road.road import RoadNetwork

    return LaneMap(RoadNetwork.straight_road_network(lanes=3, length=2000))


@pytest.fixture(scope="module")
def crossing():
    env = SceneEnv(get_scenario("intersection"), 0)
    env.reset()
    return env.lanes


def _straight_track(x0, lane_id, speed, y=None, acc=0.0):
    out, x, v = [], x0, speed
    for _ in range(STEPS):
        out.append(((x, 4.0 * lane_id if y is None else y), 0.0, v, ("0", "1", lane_id), ("0", "1", lane_id)))
        x += v * DT
        v = max(0.0, v + acc * DT)
    return out


def test_lone_car_on_straight_road_is_slight(straight):
    h = _buffer(straight, {0: _straight_track(100.0, 1, 25.0)})
    r = label_vehicle(h, straight, 0, 0, STEPS)
    assert r.level == SLIGHT and r.max_neighbours == 0 and not (r.turning or r.lane_change or r.hard_braking)


def test_far_traffic_stays_slight(straight):
    tracks = {0: _straight_track(100.0, 1, 25.0), 1: _straight_track(300.0, 0, 25.0), 2: _straight_track(-200.0, 2, 25.0)}
    assert label_level(_buffer(straight, tracks), straight, 0, 0, STEPS) == SLIGHT


def test_lane_change_nearby_is_moderate(straight):
    change = _straight_track(120.0, 0, 25.0)
    change = [(p, hd, v, ("0", "1", 0 if t < 25 else 1), ("0", "1", 1)) for t, (p, hd, v, _, _) in enumerate(change)]
    tracks = {0: _straight_track(100.0, 1, 25.0), 1: change}
    r = label_vehicle(_buffer(straight, tracks), straight, 0, 0, STEPS)
    assert r.lane_change and r.level == MODERATE


def test_hard_braking_is_moderate(straight):
    h = _buffer(straight, {0: _straight_track(100.0, 1, 25.0, acc=-6.0)})
    r = label_vehicle(h, straight, 0, 0, STEPS)
    assert r.hard_braking and r.level == MODERATE


def test_dense_platoon_without_turns_is_moderate(straight):
    tracks = {i: _straight_track(100.0 + 12.0 * i, i % 3, 25.0) for i in range(5)}
    r = label_vehicle(_buffer(straight, tracks), straight, 2, 0, STEPS)
    assert r.max_neighbours >= DEFAULT_LABELS.moderate_neighbours and r.level == MODERATE


def _along(lane, key, s0, speed):
    out, s = [], s0
    for _ in range(STEPS):
        s_c = min(s, lane.length - 0.01)
        out.append((lane.position(s_c, 0.0), lane.heading_at(s_c), speed, key, key))
        s += speed * DT
    return out


def test_dense_intersection_with_turning_car_is_strong(crossing):
    left = ("ir0", "il1", 0)  # the south approach's left turn
    tracks = {0: _along(crossing.lane(left), left, 0.0, 4.0)}
    # four cars waiting on the other approaches, close to the junction
    for i, key in enumerate([("o1", "ir1", 0), ("o2", "ir2", 0), ("o3", "ir3", 0), ("o0", "ir0", 0)], start=1):
        lane = crossing.lane(key)
        tracks[i] = _along(lane, key, lane.length - 8.0, 0.0)
    r = label_vehicle(_buffer(crossing, tracks), crossing, 0, 0, STEPS)
    assert r.turning and r.in_junction and r.max_neighbours >= 3
    assert r.level == STRONG


def test_lone_turning_car_is_not_strong(crossing):
    left = ("ir0", "il1", 0)
    h = _buffer(crossing, {0: _along(crossing.lane(left), left, 0.0, 4.0)})
    r = label_vehicle(h, crossing, 0, 0, STEPS)
    assert r.turning and r.level == MODERATE


def test_thresholds_are_configurable(straight):
    tracks = {i: _straight_track(100.0 + 12.0 * i, i % 3, 25.0) for i in range(5)}
    h = _buffer(straight, tracks)
    assert label_level(h, straight, 2, 0, STEPS, LabelConfig(moderate_neighbours=10)) == SLIGHT


def test_labels_on_real_rollouts_cover_levels():
    env = SceneEnv(get_scenario("intersection"), 1)
    env.reset()
    env.make_ego_idm()
    for _ in range(60):
        env.step(None)
    levels = {label_level(env.history, env.lanes, vid, 0, 60)
              for vid in np.flatnonzero(env.history.valid[:60, : env.history.num_vehicles].all(0))}
    assert levels <= {SLIGHT, MODERATE, STRONG} and levels
    with pytest.raises(ValueError):
        label_vehicle(env.history, env.lanes, 0, 100, 90)
