"""Interaction labels (slight / moderate / strong) from highway-env scene state.

The label of a vehicle over a window of steps [t_start, t_end) of a `HistoryBuffer` (the
whole 5 s of a dataset sample, or any window of a closed-loop episode):

* neighbours: the most vehicles within `neighbour_radius_m` of it at any one step;
* the vehicles "around" it: those within the radius at any step of the window;
* events, for the vehicle itself and for those around it:
  - a lane change (the lane id changes within a road, or the target lane differs from the lane);
  - cutting across: a vehicle changing lanes into a lane where another vehicle is within
    `cut_in_radius_m` of it (cut-ins, ramp merges), while it heads for that lane or at the step
    it arrives on it; both vehicles take part;
  - a turn in a junction: on an `is_intersection` lane that turns, or a heading change above
    `turn_heading_change_rad` while on a junction lane; a roundabout's ring is not a turn by
    itself (every vehicle on it "turns"): on the ring, entering or leaving it within the window
    is the turn;
  - yielding (highway-env's `is_yielding` flag);
  - sustained hard braking: deceleration (from the speed differences) below `hard_brake_mps2`
    for at least `hard_brake_min_steps` consecutive steps.

Rules (paper Sec. 5.2.2 turned into thresholds):

* strong: "a dense traffic environment with numerous surrounding vehicles engaging in turning
  manoeuvres": at least `strong_neighbours` neighbours (more than moderate needs) and the vehicle
  or one around it turns or cuts across;
* moderate: not strong, but at least `moderate_neighbours` neighbours, or any event around it,
  or on a junction lane ("more vehicles, frequently at intersections, but still without turning");
* slight: otherwise (few neighbours, nothing turning or changing lanes around it).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from highway_env.road.lane import CircularLane

from predictor.sample import LANE_ATTRS, STEP_S, TURN_NONE
from scenarios import InteractionLevel

from sim.scene.env import HistoryBuffer
from sim.scene.lanes import LaneMap

SLIGHT, MODERATE, STRONG = InteractionLevel.SLIGHT, InteractionLevel.MODERATE, InteractionLevel.STRONG
_INTERSECTION = LANE_ATTRS.index("is_intersection")
_TURN = LANE_ATTRS.index("turn_direction")


@dataclass(frozen=True)
class LabelConfig:
    """Named thresholds of the interaction label."""

    #: Vehicles closer than this are neighbours [m].
    neighbour_radius_m: float = 30.0
    #: At least this many simultaneous neighbours make a sample moderate.
    moderate_neighbours: int = 3
    #: Turning or cutting across with at least this many simultaneous neighbours makes a sample
    #: strong; must exceed `moderate_neighbours`.
    strong_neighbours: int = 6
    #: A heading change over the window above this is a turn [rad] (45 degrees).
    turn_heading_change_rad: float = np.pi / 4
    #: Acceleration below this is hard braking [m/s^2] ...
    hard_brake_mps2: float = -3.0
    #: ... when it lasts at least this many consecutive steps (0.5 s at 10 Hz).
    hard_brake_min_steps: int = 5
    #: A lane change into a lane with another vehicle closer than this cuts across [m].
    cut_in_radius_m: float = 20.0

    def __post_init__(self) -> None:
        if self.strong_neighbours <= self.moderate_neighbours:
            raise ValueError(
                f"LabelConfig.strong_neighbours ({self.strong_neighbours}) must exceed moderate_neighbours "
                f"({self.moderate_neighbours}): the strong level needs denser traffic than the moderate one"
            )
        if self.hard_brake_min_steps < 1:
            raise ValueError(f"LabelConfig.hard_brake_min_steps must be >= 1, got {self.hard_brake_min_steps}")
        for name in ("neighbour_radius_m", "cut_in_radius_m"):
            if getattr(self, name) <= 0:
                raise ValueError(f"LabelConfig.{name} must be > 0, got {getattr(self, name)}")

    def summary(self) -> dict:
        return asdict(self)


DEFAULT_LABELS = LabelConfig()


@dataclass(frozen=True)
class LabelResult:
    level: InteractionLevel
    max_neighbours: int
    turning: bool  #: the vehicle turns in a junction
    turning_around: bool  #: a vehicle around it turns in a junction
    lane_change: bool  #: the vehicle or one around it changes lanes
    cut_across: bool  #: the vehicle or one around it cuts across another's lane (or is cut in on)
    yielding: bool  #: the vehicle or one around it yields
    hard_braking: bool  #: the vehicle or one around it brakes hard
    in_junction: bool  #: the vehicle is on a junction lane at some step

    @property
    def name(self) -> str:
        return InteractionLevel(self.level).label


def ring_lanes(lanes: LaneMap) -> np.ndarray:
    """[num_lanes] bool: the lanes of a roundabout's ring, i.e. circular lanes continued by a
    circular lane about the same centre (an intersection's turn lanes lead onto straight lanes)."""
    graph = lanes.network.graph
    out = np.zeros(lanes.num_lanes, bool)
    for code, (_, end, _) in enumerate(lanes.keys):
        lane = lanes.lane(code)
        if not isinstance(lane, CircularLane):
            continue
        for following in graph.get(end, {}).values():
            if any(isinstance(nxt, CircularLane) and np.allclose(nxt.center, lane.center) for nxt in following):
                out[code] = True
                break
    return out


def _longest_run(flags: np.ndarray) -> np.ndarray:
    """[T, N] bool -> [N] the longest run of consecutive True per column."""
    run = np.zeros(flags.shape[1], np.int64)
    best = run.copy()
    for row in flags:
        run = (run + 1) * row
        best = np.maximum(best, run)
    return best


def _window(history: HistoryBuffer, t_start: int, t_end: int) -> slice:
    t0 = max(0, int(t_start))
    t1 = min(history.num_steps, int(t_end))
    if t1 <= t0:
        raise ValueError(f"empty label window [{t_start}, {t_end}) for a history of {history.num_steps} steps")
    return slice(t0, t1)


def label_vehicle(
    history: HistoryBuffer,
    lanes: LaneMap,
    vehicle_id: int,
    t_start: int,
    t_end: int,
    config: LabelConfig = DEFAULT_LABELS,
) -> LabelResult:
    """The interaction label of `vehicle_id` over steps [t_start, t_end) (see the module docstring)."""
    w = _window(history, t_start, t_end)
    nv = history.num_vehicles
    valid = history.valid[w, :nv]
    pos = history.pos[w, :nv]
    me = vehicle_id
    mine = valid[:, me]
    if not mine.any():
        raise ValueError(f"vehicle {vehicle_id} is not observed in steps [{t_start}, {t_end})")

    d2 = ((pos - pos[:, me: me + 1]) ** 2).sum(-1)
    near = valid & mine[:, None] & (d2 <= config.neighbour_radius_m ** 2)
    near[:, me] = False
    max_neighbours = int(near.sum(axis=1).max())
    around = near.any(axis=0)  # [nv]
    involved = around.copy()
    involved[me] = True

    moves = _LaneMoves.of(history.lane[w, :nv], history.target_lane[w, :nv], valid, lanes)
    cut_v = _cutting_across(moves, pos, involved, config)
    turning_v, on_junction = _turning(history, w, moves, valid, lanes, config)
    yielding_v = (history.yielding[w, :nv] & valid).any(axis=0)
    speed = history.speed[w, :nv]
    acc = np.diff(speed, axis=0) / STEP_S
    if acc.size:
        brake_v = _longest_run(moves.both & (acc < config.hard_brake_mps2)) >= config.hard_brake_min_steps
    else:
        brake_v = np.zeros(nv, bool)

    turning = bool(turning_v[me])
    turning_around = bool((turning_v & around).any())
    lane_change = bool((moves.lane_change & involved).any())
    cut_across = bool((cut_v & involved).any())
    yielding = bool((yielding_v & involved).any())
    hard_braking = bool((brake_v & involved).any())
    in_junction = bool(on_junction[:, me].any())

    if (turning or turning_around or cut_across) and max_neighbours >= config.strong_neighbours:
        level = STRONG
    elif (
        max_neighbours >= config.moderate_neighbours
        or turning or turning_around or lane_change or cut_across or yielding or hard_braking or in_junction
    ):
        level = MODERATE
    else:
        level = SLIGHT
    return LabelResult(level, max_neighbours, turning, turning_around, lane_change, cut_across, yielding,
                       hard_braking, in_junction)


@dataclass(frozen=True)
class _LaneMoves:
    """The lane changes of every vehicle over a window of T steps, N vehicles."""

    lane: np.ndarray  #: [T, N] lane code (-1: none)
    target: np.ndarray  #: [T, N] target lane code (-1: none)
    lane_ok: np.ndarray  #: [T, N] observed on a lane
    both: np.ndarray  #: [T-1, N] observed on a lane at this step and the next
    changed: np.ndarray  #: [T-1, N] the lane code changed within the same road into the next step
    changing: np.ndarray  #: [T, N] the target lane differs from the lane, in the same road
    lane_change: np.ndarray  #: [N] changed or changing at some step

    @classmethod
    def of(cls, lane: np.ndarray, target: np.ndarray, valid: np.ndarray, lanes: LaneMap) -> "_LaneMoves":
        lane_ok = valid & (lane >= 0)
        group = np.where(lane_ok, lanes.lane_group[lane.clip(0)], -1)
        # Lane change: a change of lane code within the same road between consecutive valid steps,
        # or a target lane that differs from the lane in the same road.
        both = lane_ok[1:] & lane_ok[:-1]
        changed = both & (group[1:] == group[:-1]) & (lane[1:] != lane[:-1])
        target_ok = lane_ok & (target >= 0)
        tgroup = np.where(target_ok, lanes.lane_group[target.clip(0)], -2)
        changing = target_ok & (tgroup == group) & (target != lane)
        return cls(lane, target, lane_ok, both, changed, changing, changed.any(axis=0) | changing.any(axis=0))


def _cutting_across(moves: _LaneMoves, pos: np.ndarray, involved: np.ndarray, config: LabelConfig) -> np.ndarray:
    """[N] bool: among the vehicles involved, j heads into the lane k is on (its target lane while
    changing, or the lane it has just arrived on) within cut_in_radius_m of k; both take part.
    Computed as [T, n, n] over the n involved vehicles only."""
    lane, lane_ok = moves.lane, moves.lane_ok
    arrived = np.zeros_like(lane_ok)
    arrived[1:] = moves.changed
    into = np.where(moves.changing, moves.target, np.where(arrived, lane, -1))
    sub = np.flatnonzero(involved)
    dist2 = ((pos[:, sub, None] - pos[:, None, sub]) ** 2).sum(-1)
    cut = ((into[:, sub, None] >= 0) & lane_ok[:, None, sub] & (into[:, sub, None] == lane[:, None, sub])
           & (dist2 <= config.cut_in_radius_m ** 2))
    cut &= ~np.eye(sub.size, dtype=bool)[None]
    cut_v = np.zeros(involved.size, bool)
    cut_v[sub] = cut.any(axis=(0, 2)) | cut.any(axis=(0, 1))
    return cut_v


def _turning(history: HistoryBuffer, w: slice, moves: _LaneMoves, valid: np.ndarray, lanes: LaneMap,
             config: LabelConfig) -> tuple[np.ndarray, np.ndarray]:
    """([N] turning in a junction, [T, N] on a junction lane): on a junction lane that turns, or a
    large heading change while on a junction lane at some step; on a roundabout ring only
    entering or leaving it."""
    lane, lane_ok = moves.lane, moves.lane_ok
    nv = valid.shape[1]
    attr = lanes.lane_attr
    ring = lane_ok & ring_lanes(lanes)[lane.clip(0)]
    on_junction = lane_ok & (attr[lane.clip(0), _INTERSECTION] > 0.5)
    off_ring_junction = on_junction & ~ring
    turn_lane = off_ring_junction & (attr[lane.clip(0), _TURN] != TURN_NONE)
    heading = np.unwrap(np.where(valid, history.heading[w, :nv], 0.0), axis=0)
    first = np.argmax(valid, axis=0)
    last = valid.shape[0] - 1 - np.argmax(valid[::-1], axis=0)
    cols = np.arange(nv)
    heading_change = np.abs(heading[last, cols] - heading[first, cols])
    enters_or_leaves_ring = ring.any(axis=0) & (lane_ok & ~ring).any(axis=0)
    turning_v = (turn_lane.any(axis=0) | enters_or_leaves_ring
                 | ((heading_change > config.turn_heading_change_rad) & off_ring_junction.any(axis=0)))
    return turning_v, on_junction


def label_level(history: HistoryBuffer, lanes: LaneMap, vehicle_id: int, t_start: int, t_end: int,
                config: LabelConfig = DEFAULT_LABELS) -> int:
    """Just the level (0 slight, 1 moderate, 2 strong) of `label_vehicle`."""
    return label_vehicle(history, lanes, vehicle_id, t_start, t_end, config).level
