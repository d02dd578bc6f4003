"""Polyline arc length and projections, by hand."""
import numpy as np
import pytest

from motion.polyline import (nearest_segment, polyline_arclength, polyline_length, project_on_polyline,
                             project_on_segments)

#: An L: 10 m along +x, then 10 m along +y.
ELL = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])


def test_arclength_and_length():
    np.testing.assert_array_equal(polyline_arclength(ELL), [0.0, 10.0, 20.0])
    assert polyline_length(ELL) == 20.0


def test_point_on_segment_inside_and_beyond_its_ends():
    t, d = project_on_segments(np.array([[3.0, 4.0], [-2.0, 0.0], [13.0, 4.0]]), np.zeros(2), np.array([10.0, 0.0]))
    np.testing.assert_allclose(t, [0.3, 0.0, 1.0])
    np.testing.assert_allclose(d, [4.0, 2.0, 5.0])


@pytest.mark.parametrize("point, s, d", [
    ((5.0, 2.0), 5.0, 2.0),  # beside the first leg
    ((12.0, 5.0), 15.0, 2.0),  # beside the second leg
    ((11.0, -1.0), 10.0, np.sqrt(2.0)),  # outside the corner: the corner itself
])
def test_projection_on_a_polyline(point, s, d):
    arclength, distance = project_on_polyline(np.array([point]), ELL)
    assert arclength[0] == pytest.approx(s) and distance[0] == pytest.approx(d)


def test_windowed_projection_keeps_to_the_window():
    # A hairpin: the point (5, 1) lies 1 m from both legs; near s = 25 only the return leg is searched.
    hairpin = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 2.0], [0.0, 2.0]])
    s_all, _ = project_on_polyline(np.array([[5.0, 0.9]]), hairpin)
    s_near, d_near = project_on_polyline(np.array([[5.0, 0.9]]), hairpin, near_s=17.0, search_m=3.0)
    assert s_all[0] == pytest.approx(5.0)
    assert s_near[0] == pytest.approx(17.0) and d_near[0] == pytest.approx(1.1)


def test_nearest_segment_finds_the_foot_project_on_polyline_finds():
    rng = np.random.default_rng(0)
    line = np.cumsum(rng.uniform(0.5, 2.0, (20, 2)) * [1.0, 0.3], axis=0)
    points = line[rng.integers(0, 20, 50)] + rng.normal(0, 1.0, (50, 2))
    idx, frac = nearest_segment(line, points)
    arclength = polyline_arclength(line)
    s = arclength[idx] + frac * np.diff(arclength)[idx]
    np.testing.assert_allclose(s, project_on_polyline(points, line)[0], atol=1e-9)


def test_nearest_segment_in_chunks_is_the_whole_arrays_computation_bitwise():
    from motion.polyline import NEAREST_CHUNK

    rng = np.random.default_rng(1)
    line = np.cumsum(rng.uniform(0.5, 2.0, (40, 2)) * [1.0, 0.4], axis=0)
    points = rng.uniform(line.min(0) - 5.0, line.max(0) + 5.0, (2 * NEAREST_CHUNK + 7, 2))
    dx, dy = np.diff(line[:, 0]), np.diff(line[:, 1])  # the formula over whole [n, S] arrays
    rx, ry = points[:, :1] - line[None, :-1, 0], points[:, 1:2] - line[None, :-1, 1]
    frac = np.clip((rx * dx + ry * dy) / (dx * dx + dy * dy), 0.0, 1.0)
    ex, ey = rx - frac * dx, ry - frac * dy
    want = np.argmin(ex * ex + ey * ey, axis=1)
    idx, got = nearest_segment(line, points)
    np.testing.assert_array_equal(idx, want)
    np.testing.assert_array_equal(got, frac[np.arange(len(points)), want])
    empty_idx, empty_frac = nearest_segment(line, np.zeros((0, 2)))
    assert empty_idx.shape == empty_frac.shape == (0,)


def test_a_line_of_one_point_is_refused():
    with pytest.raises(ValueError, match="at least 2 points"):
        project_on_polyline(np.zeros((1, 2)), np.zeros((1, 2)))
