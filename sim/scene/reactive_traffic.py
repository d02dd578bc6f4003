"""Reactive background traffic (`--traffic reactive`): IDM along each vehicle's route, braking for
anything in its path ahead, the ego included.

highway-env's `IDMVehicle` looks for its leader in its own lane only (and in the lane it changes
to), so it drives into a vehicle that stands across its path: a car already inside a junction, a
car entering the roundabout ring, an ego stopped in a conflict area. nuPlan's reactive agents
(its IDM agents) instead look along their route path: the path buffered to the agent's width is
intersected with every other agent's footprint, and IDM is applied to the nearest one.

Reactive traffic does the same on highway-env's vehicles:

* the **path ahead** of a vehicle starts at its front bumper on its lane and follows its route
  (highway-env's `route`, the lanes `RoadNetwork.next_lane` would take, on a copy of the route
  so nothing is consumed) for `lookahead(speed)` metres, sampled every `spacing_m`;
* its **corridor** is that path cut into pieces of the vehicle's width plus `lateral_margin_m` on
  each side (`corridor_pieces`; highway-env's lane following lags the centre line on curves);
  while it changes lanes, the corridors along both its current and its target lane count, the
  harder braking wins (as highway-env's IDM checks both lanes);
* the **obstacles** are the boxes of every other vehicle on the road (the ego, crashed and
  stopped vehicles included) and, as nuPlan's agents project theirs, every other reactive
  vehicle's footprint projected along its own path by speed x its time headway (only for
  vehicles whose centre is ahead of the follower's front bumper, so a close follower's
  projection never reads as an obstacle ahead of the car it follows);
* the **leader** is the obstacle that touches the corridor nearest along the path; the gap is the
  path's arc length from the front bumper to the first corridor piece it touches (at most one
  piece early), its speed is the leader's speed along the path there (a crossing car moves
  across the path: about 0);
* the **acceleration** is IDM (motion/idm.py) with the vehicle's own highway-env constants of
  the scene (COMFORT_ACC_MAX, COMFORT_ACC_MIN, DISTANCE_WANTED less the vehicle's length as the
  bumper-to-bumper standstill gap, TIME_WANTED, DELTA) and its target speed capped by its lane's
  limit, clipped to +-ACC_MAX as highway-env's is.

Steering, lane following, route choice and MOBIL lane changes stay highway-env's (the vehicle's
own class: a reactive AggressiveVehicle changes lanes as an AggressiveVehicle); only the
longitudinal command is replaced. `ReactiveTraffic` is installed on one road: before each
`road.act()` it computes every reactive vehicle's command from one snapshot of the road (so
the order vehicles act in does not matter), then highway-env's act runs and each
`ReactiveVehicle.act` swaps in its command. Nothing here draws random numbers: a seed's
rollout stays deterministic.

The default traffic mode ("default") leaves highway-env's behaviour models untouched.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from motion.boxes import box_corners, boxes_overlap
from motion.idm import desired_gap, idm_acceleration
from sim.scene.lanes import LaneIndex, sample_lane

#: Attribute a reactive vehicle's longitudinal command for the coming act is stored under.
COMMAND_ATTR = "_reactive_acceleration"


@dataclass(frozen=True)
class ReactiveTrafficConfig:
    """How far and how finely a reactive vehicle looks along its path."""

    #: Path sample spacing, which is also the length of a corridor piece [m].
    spacing_m: float = 1.0
    #: The path ahead is max(min_lookahead_m, speed x lookahead_s) long [m]: at highway-env's
    #: constants IDM still brakes at 1.5 m/s^2 for a stopped car 120 m ahead of a car at 20 m/s.
    min_lookahead_m: float = 50.0
    lookahead_s: float = 6.0
    #: Corridor pieces are this much longer than their spacing, so that they close on bends [m].
    piece_overlap_m: float = 0.2
    #: The corridor is the vehicle's width plus this on each side [m]: highway-env's lane following
    #: lags the centre line on curves (a turn across the intersection cuts its corner by about 1 m),
    #: while a neighbour centred in the next lane (4 m over) stays 1 m clear of it.
    lateral_margin_m: float = 1.0
    #: A projected footprint is cut into pieces this long (coarser than the corridor: it is only an
    #: obstacle; the chord of a 5 m piece on the tightest ring, radius 20 m, bulges 0.16 m) [m].
    projection_piece_m: float = 5.0
    #: Obstacles whose centre is farther than the lookahead plus this from the vehicle are skipped [m].
    search_margin_m: float = 10.0
    #: At most this many lanes are chained into one path (a guard on tiny lanes).
    max_lanes: int = 12
    #: Floors of IDM's desired speed [m/s] and gap [m] (highway-env's `not_zero` floors at 0.01).
    min_desired_speed_mps: float = 0.01
    min_gap_m: float = 0.1

    def lookahead(self, speed: float) -> float:
        """Length of the path ahead [m] at `speed` [m/s]."""
        return max(self.min_lookahead_m, max(speed, 0.0) * self.lookahead_s)


# --------------------------------------------------------------------------- paths and corridors
class LaneLines:
    """Each lane's centre line sampled once: (points [n, 2], arc length [n]) by lane index.

    Lanes are static, so a deep copy of a road (the oracle's forecasts) shares this cache."""

    def __init__(self, network, spacing: float) -> None:
        self.network = network
        self.spacing = spacing
        self._lines: dict[LaneIndex, tuple[np.ndarray, np.ndarray]] = {}

    def __deepcopy__(self, memo) -> "LaneLines":
        return self

    def line(self, index: LaneIndex) -> tuple[np.ndarray, np.ndarray]:
        if index not in self._lines:
            lane = self.network.get_lane(index)
            points = sample_lane(lane, self.spacing)
            self._lines[index] = (points, np.linspace(0.0, float(lane.length), len(points)))
        return self._lines[index]


def path_ahead(lines: LaneLines, lane_index: LaneIndex, route: list | None, position: np.ndarray,
               offset: float, length: float, max_lanes: int) -> np.ndarray:
    """Points [M, 2] of the path from `offset` metres ahead of `position`'s station on `lane_index`,
    `length` metres along the lanes the vehicle's route leads to (M >= 2 unless the network ends
    at once). `route` is copied: highway-env's `next_lane` pops it."""
    network = lines.network
    route = list(route or [])
    index = lane_index
    s = float(network.get_lane(index).local_coordinates(position)[0]) + offset
    chunks: list[np.ndarray] = []
    remaining = float(length)
    for _ in range(max_lanes):
        lane = network.get_lane(index)
        lane_length = float(lane.length)
        if s < lane_length:
            s = max(s, 0.0)
            end = min(lane_length, s + remaining)
            points, arclength = lines.line(index)
            inside = points[(arclength > s) & (arclength < end)]
            chunks.append(np.vstack([lane.position(s, 0.0)[None, :], inside, lane.position(end, 0.0)[None, :]]))
            remaining -= end - s
            s = 0.0
        else:
            s -= lane_length
        if remaining <= 0.0:
            break
        nxt = network.next_lane(index, route=route, position=lane.position(lane.length, 0.0))
        if tuple(nxt) == tuple(index):
            break
        index = nxt
    if not chunks:
        return np.zeros((0, 2))
    path = np.vstack(chunks)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    return path[np.concatenate([[True], step > 1e-6])]


def corridor_pieces(path: np.ndarray, width: float, overlap: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The corridor along `path` [M, 2]: (corners [M-1, 4, 2] of one box per segment, of `width` and
    the segment's length plus `overlap`; arc length of each segment's start [M-1]; heading [M-1])."""
    if len(path) < 2:
        return np.zeros((0, 4, 2)), np.zeros(0), np.zeros(0)
    seg = np.diff(path, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    start = np.concatenate([[0.0], np.cumsum(seg_len)[:-1]])
    corners = box_corners(path[:-1] + seg / 2.0, heading, seg_len + overlap, np.full(len(seg), width))
    return corners, start, heading


@dataclass
class Obstacles:
    """What reactive vehicles brake for, at one instant: boxes [Q, 4, 2], their centres [Q, 2] and
    circumradii [Q], the index of the road vehicle each belongs to [Q] and that vehicle's speed [Q]
    and heading [Q]; `projected` [Q] marks projected footprints (not a vehicle's own box)."""

    corners: np.ndarray
    owner: np.ndarray
    speed: np.ndarray
    heading: np.ndarray
    projected: np.ndarray

    def __post_init__(self) -> None:
        self.centre = self.corners.mean(axis=1)  # [Q, 2]
        self.radius = np.sqrt(((self.corners[:, 0] - self.centre) ** 2).sum(axis=1))  # [Q]


def nearest_obstacle(pieces: np.ndarray, start: np.ndarray, heading: np.ndarray,
                     obstacles: Obstacles, candidates: np.ndarray) -> tuple[float, float] | None:
    """(gap [m], speed along the path [m/s]) of the candidate obstacle that touches the corridor
    (pieces [P, 4, 2], start [P], heading [P]) nearest along it; None if none does."""
    if len(pieces) == 0 or candidates.size == 0:
        return None
    centre = pieces.mean(axis=1)  # [P, 2]
    other = obstacles.centre[candidates]  # [C, 2]
    dx = centre[:, None, 0] - other[None, :, 0]
    dy = centre[:, None, 1] - other[None, :, 1]
    # [P, C] the obstacle's circle meets the piece's box: its centre within its radius of the piece's
    # half extents along and across the piece (a cheap superset of the overlap test)
    c, s = np.cos(heading)[:, None], np.sin(heading)[:, None]
    half_length = np.sqrt(((pieces[:, 0] - pieces[:, 3]) ** 2).sum(axis=1))[:, None] / 2.0
    half_width = np.sqrt(((pieces[:, 0] - pieces[:, 1]) ** 2).sum(axis=1))[:, None] / 2.0
    r = obstacles.radius[candidates][None, :]
    near_p, near_c = np.nonzero((np.abs(dx * c + dy * s) <= half_length + r) & (np.abs(dy * c - dx * s) <= half_width + r))
    if near_p.size == 0:
        return None
    hit = boxes_overlap(pieces[near_p], obstacles.corners[candidates[near_c]])
    if not hit.any():
        return None
    p, q = near_p[hit], candidates[near_c[hit]]
    first = int(np.argmin(start[p]))
    along = obstacles.speed[q[first]] * math.cos(obstacles.heading[q[first]] - heading[p[first]])
    return float(start[p[first]]), float(along)


# --------------------------------------------------------------------------- the vehicle
class ReactiveVehicle(IDMVehicle):
    """A highway-env IDM vehicle whose longitudinal command comes from its path corridor
    (`ReactiveTraffic`); everything else is its highway-env class's. Defines no class constants:
    the scene's (and its own class's) IDM constants are inherited."""

    def act(self, action=None) -> None:
        super().act(action)
        command = getattr(self, COMMAND_ATTR, None)
        if self.crashed or command is None or not isinstance(getattr(self, "action", None), dict):
            return
        self.action["acceleration"] = float(command)


@functools.lru_cache(maxsize=None)
def reactive_class(base: type) -> type:
    """The reactive variant of a highway-env IDMVehicle class (made once per class)."""
    if issubclass(base, ReactiveVehicle):
        return base
    return type(f"Reactive{base.__name__}", (ReactiveVehicle, base), {"__module__": __name__})


def make_reactive(vehicle) -> bool:
    """Turn a background IDM vehicle into its reactive variant in place (the object, and so its
    state, route, randomised DELTA and our id, stays); False for vehicles that are not IDM vehicles."""
    if not isinstance(vehicle, IDMVehicle):
        return False
    vehicle.__class__ = reactive_class(type(vehicle))
    return True


def reactive_command(vehicle, leader: tuple[float, float] | None, config: ReactiveTrafficConfig) -> float:
    """IDM acceleration [m/s^2] of a vehicle behind `leader` (gap [m], speed along the path [m/s]),
    or on a free road (None), with the vehicle's own highway-env constants."""
    speed = max(float(vehicle.speed), 0.0)
    target = float(getattr(vehicle, "target_speed", 0.0) or 0.0)
    lane = getattr(vehicle, "lane", None)
    if lane is not None and lane.speed_limit is not None:
        target = float(np.clip(target, 0.0, lane.speed_limit))
    target = max(abs(target), config.min_desired_speed_mps)
    a_max, b = float(vehicle.COMFORT_ACC_MAX), -float(vehicle.COMFORT_ACC_MIN)
    if leader is None:
        gap, wanted = math.inf, 0.0
    else:
        gap = max(leader[0], config.min_gap_m)
        standstill = max(float(vehicle.DISTANCE_WANTED) - float(vehicle.LENGTH), 0.0)
        wanted = desired_gap(speed, speed - leader[1], standstill, float(vehicle.TIME_WANTED), a_max, b)
    accel = idm_acceleration(speed, target, gap, wanted, a_max, exponent=float(vehicle.DELTA))
    return float(np.clip(accel, -vehicle.ACC_MAX, vehicle.ACC_MAX))


# --------------------------------------------------------------------------- the road's traffic
Corridor = tuple[np.ndarray, np.ndarray, np.ndarray]  #: corridor_pieces' (corners, start, heading)
#: A path ahead [M, 2] and its corridor.
PathCorridor = tuple[np.ndarray, Corridor]


class ReactiveTraffic:
    """Reactive traffic on one highway-env road: installed as the road's `act` (an instance
    attribute; highway-env's `Road` class is untouched), it gives every `ReactiveVehicle` on the
    road its longitudinal command, then lets highway-env's act run. `plan()` is the whole snapshot
    (public for tests)."""

    def __init__(self, road, config: ReactiveTrafficConfig = ReactiveTrafficConfig()) -> None:
        self.config = config
        self.lines = LaneLines(road.network, config.spacing_m)
        self._road = road
        self._road_act = road.act
        road.act = self.act

    def act(self) -> None:
        self.plan()
        self._road_act()

    def _corridors(self, vehicle) -> list[PathCorridor]:
        """The vehicle's corridors: along the lane it follows (its target lane) and, while it changes
        lanes, along the lane it leaves. (Its nearest lane, `lane_index`, can be a crossing connector
        inside a junction: it counts only on the target lane's road.)"""
        lanes = [vehicle.target_lane_index]
        here = vehicle.lane_index
        if here is not None and tuple(here[:2]) == tuple(lanes[0][:2]) and tuple(here) != tuple(lanes[0]):
            lanes.append(here)
        c = self.config
        paths = [path_ahead(self.lines, lane, vehicle.route, vehicle.position, vehicle.LENGTH / 2.0,
                            c.lookahead(vehicle.speed), c.max_lanes) for lane in lanes]
        width = float(vehicle.WIDTH) + 2.0 * c.lateral_margin_m
        return [(p, corridor_pieces(p, width, c.piece_overlap_m)) for p in paths]

    def _projection(self, vehicle, path: np.ndarray) -> Corridor:
        """The vehicle's footprint projected along its path (from its front bumper) by speed x
        TIME_WANTED, in pieces of about projection_piece_m."""
        reach = max(float(vehicle.speed), 0.0) * float(vehicle.TIME_WANTED)
        if reach <= 0.0 or len(path) < 2:
            return corridor_pieces(path[:0], float(vehicle.WIDTH), 0.0)
        s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        last = min(int(np.searchsorted(s, reach)), len(path) - 1)
        every = max(1, int(round(self.config.projection_piece_m / self.config.spacing_m)))
        index = np.unique(np.append(np.arange(0, last + 1, every), last))
        return corridor_pieces(path[index], float(vehicle.WIDTH), self.config.piece_overlap_m)

    def _obstacles(self, vehicles: list, corridors: dict[int, list[PathCorridor]]) -> Obstacles:
        """Every vehicle's box, and each reactive vehicle's corridor over speed x TIME_WANTED (its
        projected footprint)."""
        n = len(vehicles)
        corners = [box_corners(np.array([v.position for v in vehicles], float), np.array([v.heading for v in vehicles]),
                               np.array([v.LENGTH for v in vehicles], float), np.array([v.WIDTH for v in vehicles], float))]
        owner, speed = [np.arange(n)], [np.array([float(v.speed) for v in vehicles])]
        heading, projected = [np.array([float(v.heading) for v in vehicles])], [np.zeros(n, bool)]
        for j, paths in corridors.items():
            v = vehicles[j]
            pieces, _, piece_heading = self._projection(v, paths[0][0])
            if len(pieces):
                corners.append(pieces)
                owner.append(np.full(len(pieces), j))
                speed.append(np.full(len(pieces), float(v.speed)))
                heading.append(piece_heading)
                projected.append(np.ones(len(pieces), bool))
        return Obstacles(np.concatenate(corners), np.concatenate(owner), np.concatenate(speed),
                         np.concatenate(heading), np.concatenate(projected))

    def _candidates(self, vehicles: list, owners: np.ndarray, i: int, obstacles: Obstacles) -> np.ndarray:
        """Indices of the obstacles vehicle i may brake for: not its own, within its lookahead, and
        projected footprints only of vehicles whose centre is ahead of its front bumper."""
        v = vehicles[i]
        position = np.asarray(v.position, float)
        forward = np.array([math.cos(v.heading), math.sin(v.heading)])
        ahead = (owners - position) @ forward > v.LENGTH / 2.0  # [N]
        reach = self.config.lookahead(v.speed) + self.config.search_margin_m
        offset = obstacles.centre - position
        near = (offset * offset).sum(axis=1) <= (reach + obstacles.radius) ** 2
        usable = (obstacles.owner != i) & near & (~obstacles.projected | ahead[obstacles.owner])
        return np.flatnonzero(usable)

    def plan(self) -> None:
        """Set each reactive vehicle's command for the coming act from the road as it is now."""
        vehicles = list(self._road.vehicles)
        reactive = [i for i, v in enumerate(vehicles) if isinstance(v, ReactiveVehicle)]
        if not reactive:
            return
        corridors = {i: self._corridors(vehicles[i]) for i in reactive if not vehicles[i].crashed}
        obstacles = self._obstacles(vehicles, corridors)
        owners = np.array([v.position for v in vehicles], float)  # [N, 2]
        for i in reactive:
            vehicle = vehicles[i]
            if i not in corridors:
                setattr(vehicle, COMMAND_ATTR, None)
                continue
            candidates = self._candidates(vehicles, owners, i, obstacles)
            commands = [reactive_command(vehicle, nearest_obstacle(*c, obstacles, candidates), self.config)
                        for _, c in corridors[i]]
            setattr(vehicle, COMMAND_ATTR, min(commands))
