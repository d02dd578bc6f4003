"""Junctions rebuilt from lane centre lines: the lane graph, conflict areas and pavement on a
hand-built crossing, and nuPlan's within-one-lane-or-connected-lanes test per corner layout."""
import numpy as np
import pytest

from sim.rules.junctions import in_common_or_connected_lanes, junction_areas, outgoing_lanes, outside_polygons


def _line(a, b, n=11):
    return np.linspace(a, b, n)


def _crossing() -> list[np.ndarray]:
    """A 4-way crossing of 4 m lanes: approaches end at (0, -10) and (-10, 0); from each, a straight
    connector across to (0, 10) / (10, 0); exits leave from there. Node (0, -10): 1 approach + 1
    connector; the crossing adds a right turn from (0, -10) to (10, 0): 3 lane ends there."""
    return [
        _line([0.0, -30.0], [0.0, -10.0]),  # 0 approach from the south
        _line([0.0, -10.0], [0.0, 10.0]),  # 1 connector north
        _line([0.0, 10.0], [0.0, 30.0]),  # 2 exit north
        _line([-30.0, 0.0], [-10.0, 0.0]),  # 3 approach from the west
        _line([-10.0, 0.0], [10.0, 0.0]),  # 4 connector east
        _line([10.0, 0.0], [30.0, 0.0]),  # 5 exit east
        np.array([[0.0, -10.0], [5.0, -5.0], [10.0, 0.0]]),  # 6 connector: south to east
    ]


def test_the_lane_graph_from_shared_end_points():
    out = outgoing_lanes(_crossing())
    assert out[0].tolist() == [False, True, False, False, False, False, True]  # the approach feeds 1 and 6
    assert np.flatnonzero(out[6]).tolist() == [5] and np.flatnonzero(out[4]).tolist() == [5]
    assert not out[2].any()  # an exit leads nowhere logged


def test_conflict_area_and_pavement_of_a_crossing():
    lanes = _crossing()
    conflict, pavement = junction_areas(lanes, np.full(len(lanes), 4.0))
    # Junction nodes: (0, -10) with 3 ends and (10, 0) with 3 ends; (0, 10) and (-10, 0) have 2.
    # Connectors (junction node to junction node): only lane 6 -> one conflict area, its strip's hull.
    assert len(conflict) == 1 and len(pavement) == 2
    assert outside_polygons(np.array([5.0, -5.0]), conflict) < 0.0  # on the turn
    # The hull of the turn's strip covers the chord side of its corner: (6, -6) is 1.41 m off the
    # turn's centre line, inside; (8, -8) lies outside the hull, 2 m beyond the strip's corner edge.
    assert outside_polygons(np.array([6.0, -6.0]), conflict) < 0.0
    assert outside_polygons(np.array([8.0, -8.0]), conflict) > 0.0
    # The pavement at (0, -10) covers the inner bend between the approach and the turn: (2.5, -11)
    # is 0.5 m outside the approach's strip (x <= 2), but inside the pavement hull.
    assert outside_polygons(np.array([2.5, -11.0]), pavement) < 0.0
    # Far from the nodes nothing is added: (2.5, -25) stays 0.5 m outside (the approach's 10 m reach ends
    # at y = -20; the hull's edge there is the strip's, x = 2).
    assert outside_polygons(np.array([2.5, -25.0]), pavement) == pytest.approx(np.hypot(0.5, 5.0), abs=1e-9)


def test_outside_a_convex_polygon_inside_and_out():
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])  # counter-clockwise
    got = outside_polygons(np.array([[1.0, 1.0], [3.0, 1.0], [3.0, 3.0]]), [square])
    np.testing.assert_allclose(got, [-1.0, 1.0, np.sqrt(2.0)])
    assert outside_polygons(np.zeros(2), []) == np.inf


# --- nuPlan's "in common or connected route objects", corner by corner ---------------------------
# Lanes: 0 and 1 side by side (parallel, unconnected), 2 continues 0. Corner order of motion.boxes:
# front left, front right, rear right, rear left.
OUTGOING = np.zeros((3, 3), bool)
OUTGOING[0, 2] = True


def _corners(fl, fr, rr, rl):
    """[1, 4, 3] which of the 3 lanes hold each corner."""
    m = np.zeros((1, 4, 3), bool)
    for c, lanes in enumerate((fl, fr, rr, rl)):
        m[0, c, list(lanes)] = True
    return m


@pytest.mark.parametrize("fl, fr, rr, rl, within, why", [
    ({0}, {0}, {0}, {0}, True, "all four corners in one lane"),
    ({2}, {2}, {0}, {0}, True, "rear in a lane, front in its successor"),
    ({0, 2}, {2}, {0}, {0}, True, "front left on the seam, the rest connected"),
    ({1}, {0}, {0}, {0}, False, "front left over the edge into the parallel lane: a lane change"),
    ({1}, {1}, {0}, {0}, False, "front in the parallel lane, rear in its own"),
    (set(), {0}, {0}, {0}, False, "a corner on no lane (off the lanes)"),
    (set(), set(), set(), set(), False, "all corners off the lanes"),
])
def test_within_one_lane_or_connected_lanes(fl, fr, rr, rl, within, why):
    assert in_common_or_connected_lanes(_corners(fl, fr, rr, rl), OUTGOING).tolist() == [within], why
