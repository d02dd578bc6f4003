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


def _waiting_cars(crossing, per_approach):
    """Cars standing on every approach, `per_approach` deep, 8 m apart from the junction's edge."""
    tracks = {}
    for key in [("o1", "ir1", 0), ("o2", "ir2", 0), ("o3", "ir3", 0), ("o0", "ir0", 0)]:
        lane = crossing.lane(key)
        for k in range(per_approach):
            tracks[len(tracks) + 1] = _along(lane, key, lane.length - 8.0 - 8.0 * k, 0.0)
    return tracks


def test_dense_intersection_with_turning_car_is_strong(crossing):
    left = ("ir0", "il1", 0)  # the south approach's left turn
    tracks = {0: _along(crossing.lane(left), left, 0.0, 4.0), **_waiting_cars(crossing, 2)}
    r = label_vehicle(_buffer(crossing, tracks), crossing, 0, 0, STEPS)
    assert r.turning and r.in_junction and r.max_neighbours >= DEFAULT_LABELS.strong_neighbours
    assert r.level == STRONG


def test_turning_among_few_cars_is_moderate(crossing):
    """Strong needs more neighbours than moderate (6 against 3)."""
    left = ("ir0", "il1", 0)
    tracks = {0: _along(crossing.lane(left), left, 0.0, 4.0), **_waiting_cars(crossing, 1)}
    r = label_vehicle(_buffer(crossing, tracks), crossing, 0, 0, STEPS)
    assert r.turning and DEFAULT_LABELS.moderate_neighbours <= r.max_neighbours < DEFAULT_LABELS.strong_neighbours
    assert r.level == MODERATE


def test_strong_must_need_more_neighbours_than_moderate():
    assert DEFAULT_LABELS.strong_neighbours > DEFAULT_LABELS.moderate_neighbours
    with pytest.raises(ValueError, match="strong_neighbours"):
        LabelConfig(moderate_neighbours=4, strong_neighbours=4)
    with pytest.raises(ValueError, match="hard_brake_min_steps"):
        LabelConfig(hard_brake_min_steps=0)


def test_one_step_braking_is_not_hard_braking(straight):
    """A single step below the threshold (a speed glitch) is not hard braking; 0.5 s of it is."""
    track = _straight_track(100.0, 1, 25.0)
    track[20] = (track[20][0], 0.0, 23.0, *track[20][3:])  # -20 m/s^2 for one step, then back
    r = label_vehicle(_buffer(straight, {0: track}), straight, 0, 0, STEPS)
    assert not r.hard_braking and r.level == SLIGHT
    short = DEFAULT_LABELS.hard_brake_min_steps - 1
    brake = _straight_track(100.0, 1, 25.0)
    for t in range(10, STEPS):  # -6 m/s^2 for `short` steps only, constant speed afterwards
        brake[t] = (brake[t][0], 0.0, 25.0 - 0.6 * min(t - 9, short), *brake[t][3:])
    assert not label_vehicle(_buffer(straight, {0: brake}), straight, 0, 0, STEPS).hard_braking


def _cut_in_scene(neighbours):
    """Focal car 0 in lane 1; car 1 in lane 0, 10 m ahead, changes into lane 1 at step 20;
    `neighbours` - 1 more cars in lanes 0 and 2 within 25 m, all at 20 m/s."""
    tracks = {0: _straight_track(100.0, 1, 20.0)}
    cut = _straight_track(110.0, 0, 20.0)
    tracks[1] = [(p, hd, v, ("0", "1", 0 if t < 24 else 1), ("0", "1", 0 if t < 20 else 1))
                 for t, (p, hd, v, _, _) in enumerate(cut)]
    offsets = [-20.0, -10.0, 0.0, 10.0, 20.0, -25.0, 25.0]
    for i in range(neighbours - 1):
        tracks[2 + i] = _straight_track(100.0 + offsets[i // 2 % len(offsets)] + (i % 2), 2 if i % 2 else 0,
                                        20.0)
    return tracks


def test_cut_in_in_dense_traffic_is_strong(straight):
    r = label_vehicle(_buffer(straight, _cut_in_scene(8)), straight, 0, 0, STEPS)
    assert r.cut_across and r.lane_change and not r.turning
    assert r.max_neighbours >= DEFAULT_LABELS.strong_neighbours and r.level == STRONG


def test_cut_in_in_light_traffic_is_moderate(straight):
    r = label_vehicle(_buffer(straight, _cut_in_scene(2)), straight, 0, 0, STEPS)
    assert r.cut_across and r.level == MODERATE


def test_lane_change_far_from_anyone_is_not_cutting_across(straight):
    change = [(p, hd, v, ("0", "1", 0 if t < 24 else 1), ("0", "1", 0 if t < 20 else 1))
              for t, (p, hd, v, _, _) in enumerate(_straight_track(125.0, 0, 20.0))]
    r = label_vehicle(_buffer(straight, {0: _straight_track(100.0, 1, 20.0), 1: change}), straight, 0, 0, STEPS)
    assert r.lane_change and not r.cut_across and r.level == MODERATE


@pytest.fixture(scope="module")
def roundabout():
    env = SceneEnv(get_scenario("roundabout-dense"), 0)
    env.reset()
    return env.lanes


def _along_route(lanes, keys, s0, speed):
    """A car driving through consecutive lanes `keys` from s0 on the first one."""
    out, k, s = [], 0, s0
    for _ in range(STEPS):
        while s > lanes.lane(keys[k]).length and k + 1 < len(keys):
            s -= lanes.lane(keys[k]).length
            k += 1
        lane = lanes.lane(keys[k])
        s_c = min(s, lane.length - 0.01)
        out.append((lane.position(s_c, 0.0), lane.heading_at(s_c), speed, keys[k], keys[k]))
        s += speed * DT
    return out


_RING_NODES = ["se", "ex", "ee", "nx", "ne", "wx", "we", "sx", "se"]


def _ring(lane_id):
    return [(a, b, lane_id) for a, b in zip(_RING_NODES[:-1], _RING_NODES[1:])] * 2


def _ring_traffic(lanes, s_focal):
    """Ten cars circulating on both ring lanes, 10 m apart around arc length s_focal."""
    offsets = (-20.0, -10.0, 0.0, 10.0, 20.0)
    tracks = {}
    for lane_id in (0, 1):
        for ds in offsets:
            if lane_id == 0 and ds == 0.0:
                continue
            tracks[len(tracks) + 1] = _along_route(lanes, _ring(lane_id), s_focal + ds, 8.0)
    return tracks


def test_circulating_on_the_ring_is_not_a_turn(roundabout):
    """The ring is not a junction turn for every vehicle on it."""
    tracks = {0: _along_route(roundabout, _ring(0), 110.0, 8.0), **_ring_traffic(roundabout, 110.0)}
    r = label_vehicle(_buffer(roundabout, tracks), roundabout, 0, 0, STEPS)
    assert r.in_junction and not r.turning and not r.turning_around
    assert r.max_neighbours >= DEFAULT_LABELS.strong_neighbours and r.level == MODERATE


def test_entering_the_ring_in_dense_traffic_is_strong(roundabout):
    entry = [("ses", "se", 0), ("se", "ex", 0), ("ex", "ee", 0), ("ee", "nx", 0)]
    tracks = {0: _along_route(roundabout, entry, roundabout.lane(entry[0]).length - 15.0, 6.0),
              **_ring_traffic(roundabout, 115.0)}
    r = label_vehicle(_buffer(roundabout, tracks), roundabout, 0, 0, STEPS)
    assert r.turning and r.max_neighbours >= DEFAULT_LABELS.strong_neighbours and r.level == STRONG


def test_lone_turning_car_is_not_strong(crossing):
    left = ("ir0", "il1", 0)
    h = _buffer(crossing, {0: _along(crossing.lane(left), left, 0.0, 4.0)})
    r = label_vehicle(h, crossing, 0, 0, STEPS)
    assert r.turning and r.level == MODERATE


def test_thresholds_are_configurable(straight):
    tracks = {i: _straight_track(100.0 + 12.0 * i, i % 3, 25.0) for i in range(5)}
    h = _buffer(straight, tracks)
    assert label_level(h, straight, 2, 0, STEPS, LabelConfig(moderate_neighbours=10, strong_neighbours=11)) == SLIGHT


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
