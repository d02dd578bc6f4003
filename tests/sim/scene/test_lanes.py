"""sim/scene/lanes.py: segments lie on highway-env's lanes; attributes; crop."""
import numpy as np
import pytest

from predictor.sample import LANE_ATTRS, TURN_LEFT, TURN_NONE, TURN_RIGHT
from scenarios import SCENARIOS, get_scenario
from sim.scene.env import SceneEnv
from sim.scene.lanes import SEGMENT_LENGTH_M, LaneMap

COL = {n: i for i, n in enumerate(LANE_ATTRS)}


def _lanes(name):
    env = SceneEnv(get_scenario(name), 0)
    env.reset()
    return env, env.lanes


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_segments_lie_on_their_lanes(name):
    env, lm = _lanes(name)
    assert len(lm) > 0
    # Every lane has a limit, none above the top speed the perception range is sized for.
    from sim.loop.policies.closed_loop_config import SCENES_TOP_SPEED_MPS

    limits = lm.lane_attr[:, COL["speed_limit"]]
    assert (limits > 0).all() and limits.max() <= SCENES_TOP_SPEED_MPS
    lengths = np.linalg.norm(lm.seg_vec, axis=1)
    assert lengths.max() <= 1.02 * SEGMENT_LENGTH_M  # SineLane: s runs along the straight base
    step = max(1, len(lm) // 3000)
    for k in range(0, len(lm), step):
        lane = lm.lane(int(lm.seg_lane[k]))
        for p in (lm.seg_start[k], lm.seg_start[k] + lm.seg_vec[k]):
            lon, lat = lane.local_coordinates(p.astype(float))
            assert abs(lat) < 0.02 and -0.02 <= lon <= lane.length + 0.02
        # segment start is the lane point at its longitudinal coordinate
        assert np.allclose(lm.seg_start[k], lane.position(float(lm.seg_s[k]), 0.0), atol=2e-3)
    # every lane is covered end to end
    for code in range(lm.num_lanes):
        segs = np.flatnonzero(lm.seg_lane == code)
        lane = lm.lane(code)
        assert np.allclose(lm.seg_start[segs[0]], lane.position(0.0, 0.0), atol=2e-3)
        assert np.allclose(lm.seg_start[segs[-1]] + lm.seg_vec[segs[-1]], lane.position(lane.length, 0.0), atol=2e-3)


def test_intersection_attributes():
    env, lm = _lanes("intersection")
    # corner 0 (south): ir0 -> il3 is the right turn, ir0 -> il1 the left turn, ir0 -> il2 straight
    assert lm.attributes(("ir0", "il3", 0))["turn_direction"] == TURN_RIGHT
    assert lm.attributes(("ir0", "il1", 0))["turn_direction"] == TURN_LEFT
    assert lm.attributes(("ir0", "il2", 0))["turn_direction"] == TURN_NONE
    for key in [("ir0", "il3", 0), ("ir0", "il1", 0), ("ir0", "il2", 0)]:
        assert lm.attributes(key)["is_intersection"] == 1.0
    assert lm.attributes(("o0", "ir0", 0))["is_intersection"] == 0.0
    assert lm.attributes(("o1", "ir1", 0))["priority"] == 3.0
    assert lm.attributes(("o0", "ir0", 0))["speed_limit"] == 10.0  # highway-env's own approach limit
    # Turns: the speed-radius relation at highway-env's 9 m (right) and 13 m (left) turn radii.
    assert lm.attributes(("ir0", "il3", 0))["speed_limit"] == pytest.approx(5.685, abs=1e-3)
    assert lm.attributes(("ir0", "il1", 0))["speed_limit"] == pytest.approx(6.553, abs=1e-3)
    assert lm.attributes(("ir0", "il2", 0))["speed_limit"] == 10.0
    from highway_env.road.lane import CircularLane

    assert isinstance(lm.lane(("ir0", "il1", 0)), CircularLane)
    assert lm.lane(lm.code[("ir0", "il1", 0)]) is lm.lane(("ir0", "il1", 0))


def test_highway_and_merge_attributes():
    _, hw = _lanes("highway")
    assert (hw.seg_attr[:, COL["is_intersection"]] == 0).all() and (hw.seg_attr[:, COL["turn_direction"]] == 0).all()
    _, mg = _lanes("merge")
    assert mg.attributes(("j", "k", 0))["forbidden"] == 1.0
    assert mg.attributes(("a", "b", 0))["forbidden"] == 0.0
    _, rb = _lanes("roundabout")
    ring = [k for k in rb.keys if type(rb.lane(k)).__name__ == "CircularLane"]
    assert ring and all(rb.attributes(k)["is_intersection"] == 1.0 for k in ring)
    # Every roundabout lane has a limit: 50 km/h on the approaches, the curve speed on the ring
    # (radii 20 and 24 m) and on the entries and exits (tightest radius 20.6 m).
    limits = {k: rb.attributes(k)["speed_limit"] for k in rb.keys}
    assert limits[("ser", "ses", 0)] == pytest.approx(50 / 3.6, rel=1e-6)
    assert sorted({round(limits[k], 2) for k in ring}) == [7.74, 8.3]
    assert limits[("ses", "se", 0)] == pytest.approx(7.83, abs=0.01)
    assert all(v > 0 for v in limits.values())
    assert set(hw.seg_attr[:, COL["speed_limit"]]) == {30.0} and set(mg.seg_attr[:, COL["speed_limit"]]) == {30.0}


def test_speed_limit_rule_on_hand_made_lanes():
    from highway_env.road.lane import CircularLane, SineLane, StraightLane

    from sim.scene.lanes import (URBAN_SPEED_LIMIT_MPS, curve_speed_limit, lane_min_radius,
                                 realistic_speed_limit)

    # V = 3.4415 R^0.3861 (mph, ft): 20 m = 65.62 ft -> 17.31 mph = 7.738 m/s.
    assert curve_speed_limit(20.0) == pytest.approx(3.4415 * (20 / 0.3048) ** 0.3861 * 0.44704)
    assert curve_speed_limit(20.0) == pytest.approx(7.738, abs=1e-3)
    with pytest.raises(ValueError, match="radius_m"):
        curve_speed_limit(0.0)
    motorway = StraightLane([0, 0], [100, 0], speed_limit=30)
    assert lane_min_radius(motorway) == np.inf
    assert realistic_speed_limit(motorway, urban=False) == 30.0
    assert realistic_speed_limit(StraightLane([0, 0], [100, 0]), urban=True) == pytest.approx(URBAN_SPEED_LIMIT_MPS)
    assert realistic_speed_limit(StraightLane([0, 0], [100, 0]), urban=False) == 20.0  # not urban: its own
    ring = CircularLane([0, 0], 20.0, 0.0, np.pi / 2)
    assert lane_min_radius(ring) == 20.0
    assert realistic_speed_limit(ring, urban=True) == pytest.approx(7.738, abs=1e-3)
    wide = CircularLane([0, 0], 150.0, 0.0, 0.5, speed_limit=30)  # wider than the rule's 100 m: its own
    assert realistic_speed_limit(wide, urban=False) == 30.0
    # A sine lane's tightest radius is 1 / (amplitude x pulsation^2) = 1 / (2 x 0.1^2) = 50 m.
    sine = SineLane([0, 0], [60, 0], 2.0, 0.1, 0.0)
    assert lane_min_radius(sine, spacing=0.1) == pytest.approx(50.0, rel=0.02)


@pytest.mark.parametrize("name", ["highway", "roundabout", "intersection"])
def test_crop_matches_brute_force(name):
    _, lm = _lanes(name)
    rng = np.random.default_rng(0)
    mid = lm.seg_start.astype(float) + 0.5 * lm.seg_vec
    for _ in range(5):
        centre = mid[rng.integers(len(lm))]
        pts = centre + rng.normal(scale=20.0, size=(8, 2))
        got = lm.crop(pts, 30.0)
        d = np.linalg.norm(mid[:, None, :] - pts[None], axis=-1).min(1)
        assert np.array_equal(got, np.flatnonzero(d <= 30.0))
    assert lm.crop(np.zeros((0, 2)), 30.0).size == 0
    assert lm.crop(np.array([[1e6, 1e6]]), 30.0).size == 0


def test_segment_length_is_configurable():
    env, _ = _lanes("roundabout")
    coarse = LaneMap(env.road.network, segment_length=4.0)
    fine = LaneMap(env.road.network, segment_length=1.0)
    assert len(coarse) < len(fine)
    assert np.linalg.norm(coarse.seg_vec, axis=1).max() <= 4.0 + 1e-3
