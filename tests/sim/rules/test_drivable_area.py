"""Drivable-area compliance: how far a point lies outside a lane strip, a box's corners against the
tolerance, and PDM's sampled lanes on a real highway-env road."""
import numpy as np
from highway_env.road.road import RoadNetwork

from motion.boxes import box_corners
from sim.rules.drivable_area import EVALUATION_TOLERANCE_M, DrivableArea, off_drivable_area, outside_lane_strip


def test_outside_a_strip_and_a_box_off_the_area():
    # A 4 m lane: 2 m of half width; 2.5 m from its centre line is 0.5 m outside, 1 m from it 1 m inside.
    np.testing.assert_allclose(outside_lane_strip(np.array([2.5, 1.0]), 2.0), [0.5, -1.0])
    # nuPlan's 0.3 m tolerance: a box with a corner 0.29 m out stays on, one with 0.31 m (or the 0.9 m
    # the old 1.0 m tolerance let pass) leaves.
    assert EVALUATION_TOLERANCE_M == 0.3
    corners = np.array([[0.0, 0.29, 0.1, 0.2], [0.0, 0.0, 0.31, 0.0], [0.0, 0.5, 0.9, 0.2]])  # [3 boxes, 4 corners]
    assert off_drivable_area(corners, EVALUATION_TOLERANCE_M).tolist() == [False, True, True]


def test_the_nearest_lane_sample_decides():
    # Samples at x = 0 and x = 10 of a 4 m lane and at x = 5 of a 6 m one: (0, 2.5) is 0.5 m outside the
    # first's strip; (5, 2.5) is nearest the wide lane's sample, 0.5 m inside its strip.
    area = DrivableArea(np.array([[0.0, 0.0], [10.0, 0.0], [5.0, 0.0]]), np.array([2.0, 2.0, 3.0]), tolerance=0.25)
    np.testing.assert_allclose(area.outside(np.array([[0.0, 2.5], [5.0, 2.5]])), [0.5, -0.5])
    assert area.boxes_off(box_corners(np.array([0.0, 1.5]), 0.0, 1.0, 2.0))  # corners reach y = 2.5


def test_pdm_drivable_area_on_three_straight_lanes():
    # Lanes along x, 4 m wide, centres at y = 0, 4, 8: the road spans y in [-2, 10].
    area = DrivableArea.from_network(RoadNetwork.straight_road_network(lanes=3, length=200.0), spacing=1.0,
                                     tolerance=0.25)
    np.testing.assert_allclose(area.outside(np.array([[50.0, 4.0], [50.0, 10.5]])), [-2.0, 0.5], atol=1e-9)
    on_road = box_corners(np.array([[50.0, 4.0], [50.0, 8.5]]), np.zeros(2), 5.0, 2.0)  # y up to 9.5
    leaving = box_corners(np.array([50.0, 9.5]), 0.0, 5.0, 2.0)  # y up to 10.5: 0.5 m out, beyond 0.25
    assert area.boxes_off(on_road).tolist() == [False, False]
    assert bool(area.boxes_off(leaving))
