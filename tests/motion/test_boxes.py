"""Oriented boxes: corners, overlap, distance and clearance, by hand."""
import math

import numpy as np
import pytest

from motion.boxes import box_clearance, box_corners, box_distance, boxes_overlap


def _box(x, y, heading=0.0, length=4.0, width=2.0):
    return box_corners(np.array([x, y]), np.array(heading), np.array(length), np.array(width))


def test_corners_front_left_first():
    np.testing.assert_allclose(_box(0.0, 0.0), [[2, 1], [2, -1], [-2, -1], [-2, 1]])
    np.testing.assert_allclose(_box(1.0, 0.0, math.pi / 2), [[0, 2], [2, 2], [2, -2], [0, -2]], atol=1e-12)


@pytest.mark.parametrize("other, overlap, distance, clearance", [
    ((3.0, 0.0), True, 0.0, -1.0),  # in line, 1 m into each other
    ((6.0, 0.0), False, 2.0, 2.0),  # in line, 2 m apart
    ((0.0, 3.0), False, 1.0, 1.0),  # side by side, 1 m apart
    ((4.0, 0.0), True, 0.0, 0.0),  # touching: counts as overlapping, clearance 0
])
def test_two_boxes_in_line_or_abreast(other, overlap, distance, clearance):
    a, b = _box(0.0, 0.0), _box(*other)
    assert bool(boxes_overlap(a, b)) is overlap
    assert float(box_distance(a, b)) == pytest.approx(distance, abs=1e-12)
    assert float(box_clearance(a, b)) == pytest.approx(clearance, abs=1e-12)


def test_a_rotated_box_by_its_corner():
    # A 2 m square turned 45 degrees, its corner sqrt(2) from its centre, centred 3.5 m ahead of a
    # 4 m x 2 m box's centre: its corner 3.5 - sqrt(2) = 2.086 m out, 0.086 m beyond the front edge.
    a, b = _box(0.0, 0.0), _box(3.5, 0.0, math.pi / 4, 2.0, 2.0)
    assert not boxes_overlap(a, b)
    assert float(box_distance(a, b)) == pytest.approx(1.5 - math.sqrt(2.0))
    closer = _box(3.2, 0.0, math.pi / 4, 2.0, 2.0)
    assert boxes_overlap(a, closer) and float(box_clearance(a, closer)) < 0


def test_broadcasts_over_leading_dimensions():
    a = box_corners(np.zeros((3, 2)), np.zeros(3), 4.0, 2.0)  # [3, 4, 2]
    b = box_corners(np.array([[3.0, 0.0], [6.0, 0.0], [0.0, 3.0]]), np.zeros(3), 4.0, 2.0)
    np.testing.assert_array_equal(boxes_overlap(a, b), [True, False, False])
    np.testing.assert_allclose(box_distance(a, b), [0.0, 2.0, 1.0])
