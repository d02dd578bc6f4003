"""Where the lanes meet, from their centre lines alone: the lane graph, the junctions' conflict
areas and their pavement, as nuPlan's map layers give them.

nuPlan's maps hold lane and lane-connector polygons, and intersection polygons that include the
pavement between them. An episode log holds only the lanes' centre lines and widths
(sim/loop/episode_log.py), so the same notions are rebuilt from them:

- the lane graph: lane b is an outgoing edge of lane a when b's first point lies within
  NODE_TOLERANCE_M of a's last point (highway-env's lanes meet at shared nodes);
- a junction node: a node where at least JUNCTION_MIN_LANE_ENDS lane ends meet (a fork, a merge,
  a crossing); on our scenes the intersection's eight entry and exit nodes and the roundabout's
  eight entry and exit nodes on the outer ring. A straight road's segments meet two by two;
- a connector: a lane from a junction node to a junction node (the intersection's turns and
  crossings, the roundabout's outer ring). A conflict area (nuPlan's intersection layer) is the
  convex hull of the strips of connected connectors: the intersection's square, the roundabout's
  disc;
- nuPlan's "in common or connected route objects" (`in_common_or_connected_lanes`, what
  `classify_at_fault_collisions` and TTC read as "not in multiple lanes or non-drivable area"),
  from which lane strips hold each corner of the ego's box and the lane graph;
- a junction's pavement: the convex hull of the strips of every lane meeting at a junction node,
  each within JUNCTION_REACH_M of the node along its centre line. It covers the pavement inside
  the bend from one lane into the next, which the union of strips leaves out: a correct turn's
  inner corners cut across it (on the roundabout's entries and exits up to 0.4 m outside every
  strip, measured on highway-env's own IDM ego). Being convex, it also takes in ground beside a
  junction's mouths that a real junction may not pave: up to 2.1 m beyond the strips at the
  intersection's corners, 2.8 m between a roundabout entry and its exit.

A strip is a lane's centre line widened by half its width on either side (drivable_area.py).
Polygons are [k, 2] counter-clockwise vertices.
"""
from __future__ import annotations

import numpy as np

from motion.polyline import polyline_arclength, project_on_segments

#: Lane ends closer than this are one node of the lane graph [m].
NODE_TOLERANCE_M = 0.5
#: A node where at least this many lane ends meet is a junction node.
JUNCTION_MIN_LANE_ENDS = 3
#: A junction's pavement reaches this far along each lane meeting at its node [m].
JUNCTION_REACH_M = 10.0
#: nuPlan's corner order (front left, rear left, rear right, front right) in motion.boxes' corners.
_FL, _RL, _RR, _FR = 0, 3, 2, 1


def _end_nodes(lanes: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(node of each lane's first point [L], of its last point [L], node positions [N, 2]); -1 for
    lanes of fewer than 2 points."""
    ends = [(np.asarray(line[0], np.float64), np.asarray(line[-1], np.float64)) if len(line) >= 2 else None
            for line in lanes]
    nodes: list[np.ndarray] = []
    first, last = np.full(len(lanes), -1), np.full(len(lanes), -1)
    for i, pair in enumerate(ends):
        if pair is None:
            continue
        for which, point in ((first, pair[0]), (last, pair[1])):
            near = [k for k, q in enumerate(nodes) if np.hypot(*(q - point)) <= NODE_TOLERANCE_M]
            if near:
                which[i] = near[0]
            else:
                which[i] = len(nodes)
                nodes.append(point)
    return first, last, np.array(nodes).reshape(-1, 2)


def outgoing_lanes(lanes: list[np.ndarray]) -> np.ndarray:
    """[L, L] bool: lane b continues lane a (b starts where a ends)."""
    first, last, _ = _end_nodes(lanes)
    return (last[:, None] == first[None, :]) & (last[:, None] >= 0)


def _strip_outline(line: np.ndarray, half_width: float) -> np.ndarray:
    """Points [2 n, 2] on both edges of a lane strip along `line` [n, 2]."""
    tangent = np.gradient(line, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-9)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    return np.concatenate([line + half_width * normal, line - half_width * normal])


def _hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull [k, 2] of points [n, 2]."""
    from scipy.spatial import ConvexHull

    return points[ConvexHull(points).vertices]


def _piece(line: np.ndarray, from_start: bool, reach_m: float) -> np.ndarray:
    """The part of a centre line [n, 2] within `reach_m` of its first (or last) point along it."""
    s = polyline_arclength(line)
    keep = s <= reach_m if from_start else s >= s[-1] - reach_m
    return line[keep] if keep.sum() >= 2 else (line[:2] if from_start else line[-2:])


def junction_areas(lanes: list[np.ndarray], widths: np.ndarray) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """(conflict areas, pavement), each a list of convex polygons [k, 2], of the lanes [n_i, 2] of
    widths [L] (see the module docstring)."""
    lanes = [np.asarray(line, np.float64) for line in lanes]
    half = 0.5 * np.asarray(widths, np.float64)
    first, last, nodes = _end_nodes(lanes)
    ends_at = np.bincount(np.concatenate([first[first >= 0], last[last >= 0]]), minlength=len(nodes))
    junction = ends_at >= JUNCTION_MIN_LANE_ENDS
    pavement = []
    for node in np.flatnonzero(junction):
        meeting = [(i, True) for i in np.flatnonzero(first == node)] + [(i, False) for i in np.flatnonzero(last == node)]
        outline = [_strip_outline(_piece(lanes[i], starts, JUNCTION_REACH_M), half[i]) for i, starts in meeting]
        pavement.append(_hull(np.concatenate(outline)))
    connector = (first >= 0) & (last >= 0) & junction[np.maximum(first, 0)] & junction[np.maximum(last, 0)]
    return [_hull(np.concatenate([_strip_outline(lanes[i], half[i]) for i in group]))
            for group in _connected(connector, first, last)], pavement


def _connected(connector: np.ndarray, first: np.ndarray, last: np.ndarray) -> list[list[int]]:
    """Groups of connector lanes [L] bool that share a node, transitively."""
    groups: list[list[int]] = []
    group_nodes: list[set[int]] = []
    for i in np.flatnonzero(connector):
        ends = {int(first[i]), int(last[i])}
        joined = [g for g, n in enumerate(group_nodes) if n & ends]
        lanes, nodes = [int(i)], set(ends)
        for g in reversed(joined):
            lanes += groups.pop(g)
            nodes |= group_nodes.pop(g)
        groups.append(lanes)
        group_nodes.append(nodes)
    return groups


def in_common_or_connected_lanes(corner_in: np.ndarray, outgoing: np.ndarray) -> np.ndarray:
    """nuPlan's test of a box within one lane or connected lanes, from which lane strips hold each of
    its corners, corner_in [n, 4, L] bool (motion.boxes corner order), and the lane graph
    outgoing [L, L] bool (b continues a) -> [n] bool."""
    fl, rl, rr, fr = (corner_in[:, c] for c in (_FL, _RL, _RR, _FR))  # [n, L] each
    step = outgoing.astype(int)

    def out_of(lanes: np.ndarray) -> np.ndarray:  # each lane or its successor
        return lanes | ((lanes.astype(int) @ step) > 0)

    def into(lanes: np.ndarray) -> np.ndarray:  # each lane or its predecessor
        return lanes | ((lanes.astype(int) @ step.T) > 0)

    every_corner_on_a_lane = corner_in.any(axis=2).all(axis=1)
    common = (fl & rl & rr & fr).any(axis=1)
    rr_on, rl_on = out_of(rr), out_of(rl)
    rear = ((rl & rr_on) | (rr & rl_on)).any(axis=1)
    connected = rear & (into(fl) & rr_on & into(fr) & rl_on).any(axis=1)
    return every_corner_on_a_lane & (common | connected)


def outside_polygons(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    """How far [...] [m] points [..., 2] lie outside the nearest of convex polygons [k, 2] (CCW;
    negative inside, inf with no polygon)."""
    points = np.asarray(points, np.float64)
    out = np.full(points.shape[:-1], np.inf)
    for poly in polygons:
        start, vec = poly, np.roll(poly, -1, axis=0) - poly  # [k, 2] edges, counter-clockwise
        normal = np.stack([vec[:, 1], -vec[:, 0]], axis=1) / np.linalg.norm(vec, axis=1, keepdims=True)  # outward
        halfplane = np.einsum("...kd,kd->...k", points[..., None, :] - start, normal).max(-1)  # [...]
        _, dist = project_on_segments(points[..., None, :], start, vec)  # [..., k]
        out = np.minimum(out, np.where(halfplane <= 0.0, halfplane, dist.min(-1)))
    return out
