"""Route reference lines on the real highway-env road networks."""
import numpy as np
import pytest

from scenarios import SCENARIOS
from sim.scene.env import SceneEnv
from sim.scene.route import POINT_SPACING_M, EgoRoute, route_lanes


def _env(name):
    env = SceneEnv(SCENARIOS[name], seed=0)
    env.reset()
    return env


def _continuous(points):
    gaps = np.linalg.norm(np.diff(points, axis=0), axis=1)
    # SineLane.length is its straight-line length, so its points sit slightly further apart.
    return gaps.max() <= 1.1 * POINT_SPACING_M and gaps.min() > 0


@pytest.mark.parametrize("name,start,last_road", [
    ("intersection", ("o0", "ir0", 0), ("il1", "o1")),
    ("roundabout", ("ser", "ses", 0), ("nx", "nxs")),
])
def test_route_to_destination_follows_junctions(name, start, last_road):
    env = _env(name)
    route = EgoRoute(env.road.network, start, SCENARIOS[name].route.destination)
    assert route.route.lanes[0] == start and route.route.lanes[-1][:2] == last_road
    assert _continuous(route.route.points)
    end_lane = env.road.network.get_lane(route.route.lanes[-1])
    np.testing.assert_allclose(route.route.points[-1], end_lane.position(end_lane.length, 0), atol=1e-6)
    # The line turns through the junction (the left turn; around the ring and out north).
    d = np.diff(route.route.points, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert np.abs(heading - heading[0]).max() > np.pi / 3
    assert route.reference_lines(start) == [route.route]  # no lane alternatives on a destination route


def test_follow_the_road_through_the_merge():
    env = _env("merge")
    lanes = route_lanes(env.road.network, ("a", "b", 2), None)
    assert [lane[:2] for lane in lanes] == [("a", "b"), ("b", "c"), ("c", "d")]
    assert all(lane[2] == 2 for lane in lanes)


def test_adjacent_lanes_are_alternatives_on_the_motorway():
    env = _env("highway")
    route = EgoRoute(env.road.network, ("0", "1", 1), None)
    lines = route.reference_lines(("0", "1", 1))
    assert [line.lanes[0] for line in lines] == [("0", "1", 1), ("0", "1", 0), ("0", "1", 2)]
    offsets = [line.points[0, 1] - lines[0].points[0, 1] for line in lines]
    np.testing.assert_allclose(offsets, [0.0, -4.0, 4.0])
    edge = route.reference_lines(("0", "1", 3))
    assert [line.lanes[0][2] for line in edge] == [3, 2]


def test_window_and_tracking():
    env = _env("highway")
    route = EgoRoute(env.road.network, ("0", "1", 0), None)
    s, lat = route.route.project(np.array([500.0, 1.0]))
    assert s == pytest.approx(500.0) and lat == pytest.approx(1.0)
    pts, speed = route.route.window(s)
    assert pts[0, 0] <= 490.0 + 1 and pts[-1, 0] >= 660.0 - 1 and len(speed) == len(pts)
    assert route.progress(np.array([10.0, 0.0])) == pytest.approx(10.0)
    assert route.progress(np.array([12.0, 0.0])) == pytest.approx(12.0)


def test_bad_route_is_named():
    env = _env("intersection")
    with pytest.raises(ValueError, match="not in the road network"):
        route_lanes(env.road.network, ("nowhere", "ir0", 0), "o1")
