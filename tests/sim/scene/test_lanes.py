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
    assert lm.attributes(("o0", "ir0", 0))["speed_limit"] == 10.0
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
