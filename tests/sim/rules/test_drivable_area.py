"""Drivable-area compliance: how far a point lies outside a lane strip, and a box's corners against
the tolerance."""
import numpy as np

from sim.rules.drivable_area import EVALUATION_TOLERANCE_M, off_drivable_area, outside_lane_strip


def test_outside_a_strip_and_a_box_off_the_area():
    # A 4 m lane: 2 m of half width; 2.5 m from its centre line is 0.5 m outside, 1 m from it 1 m inside.
    np.testing.assert_allclose(outside_lane_strip(np.array([2.5, 1.0]), 2.0), [0.5, -1.0])
    # nuPlan's 0.3 m tolerance: a box with a corner 0.29 m out stays on, one with 0.31 m or 0.9 m leaves.
    assert EVALUATION_TOLERANCE_M == 0.3
    corners = np.array([[0.0, 0.29, 0.1, 0.2], [0.0, 0.0, 0.31, 0.0], [0.0, 0.5, 0.9, 0.2]])  # [3 boxes, 4 corners]
    assert off_drivable_area(corners, EVALUATION_TOLERANCE_M).tolist() == [False, True, True]
