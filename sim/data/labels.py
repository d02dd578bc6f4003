"""Interaction labels (slight / moderate / strong) from highway-env scene state (DESIGN.md section 7).

The label of a vehicle over a window of steps [t_start, t_end) of a `HistoryBuffer` (the
whole 5 s of a dataset sample, or any window of a closed-loop episode):

* neighbours: the most vehicles within `neighbour_radius_m` of it at any one step;
* the vehicles "around" it: those within the radius at any step of the window;
* events, for the vehicle itself and for those around it: a lane change (the lane id changes
  within a road, or the target lane differs from the lane), a turn in a junction (on an
  `is_intersection` lane that turns, or a heading change above `turn_heading_change_rad`),
  yielding (highway-env's `is_yielding` flag), hard braking (deceleration from the speed
  differences below `hard_brake_mps2`).

Rules (the paper's definitions turned into thresholds):

* strong: turning (the vehicle or one around it) in traffic of at least `strong_neighbours`;
* moderate: not strong, but at least `moderate_neighbours` neighbours, or any event
  (lane change, turn, yielding, hard braking) around it, or on a junction lane;
* slight: otherwise (few neighbours, nothing turning or changing lanes around it).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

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
    #: Turning with at least this many simultaneous neighbours makes a sample strong.
    strong_neighbours: int = 3
    #: A heading change over the window above this is a turn [rad] (45 degrees).
    turn_heading_change_rad: float = np.pi / 4
    #: Acceleration below this is hard braking [m/s^2].
    hard_brake_mps2: float = -3.0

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
    yielding: bool  #: the vehicle or one around it yields
    hard_braking: bool  #: the vehicle or one around it brakes hard
    in_junction: bool  #: the vehicle is on a junction lane at some step

    @property
    def name(self) -> str:
        return InteractionLevel(self.level).label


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

    lane = history.lane[w, :nv]
    target = history.target_lane[w, :nv]
    lane_ok = valid & (lane >= 0)
    group = np.where(lane_ok, lanes.lane_group[lane.clip(0)], -1)
    # Lane change: a change of lane code within the same road between consecutive valid steps,
    # or a target lane that differs from the lane in the same road.
    both = lane_ok[1:] & lane_ok[:-1]
    changed = both & (group[1:] == group[:-1]) & (lane[1:] != lane[:-1])
    target_ok = lane_ok & (target >= 0)
    tgroup = np.where(target_ok, lanes.lane_group[target.clip(0)], -2)
    changing = target_ok & (tgroup == group) & (target != lane)
    lane_change_v = changed.any(axis=0) | changing.any(axis=0)

    # Turning in a junction: on a junction lane that turns, or a large heading change while on a
    # junction lane at some step.
    attr = lanes.lane_attr
    on_junction = lane_ok & (attr[lane.clip(0), _INTERSECTION] > 0.5)
    turn_lane = on_junction & (attr[lane.clip(0), _TURN] != TURN_NONE)
    heading = np.unwrap(np.where(valid, history.heading[w, :nv], 0.0), axis=0)
    first = np.argmax(valid, axis=0)
    last = valid.shape[0] - 1 - np.argmax(valid[::-1], axis=0)
    cols = np.arange(nv)
    heading_change = np.abs(heading[last, cols] - heading[first, cols])
    turning_v = turn_lane.any(axis=0) | ((heading_change > config.turn_heading_change_rad) & on_junction.any(axis=0))

    yielding_v = (history.yielding[w, :nv] & valid).any(axis=0)
    speed = history.speed[w, :nv]
    acc = np.diff(speed, axis=0) / STEP_S
    brake_v = (both & (acc < config.hard_brake_mps2)).any(axis=0) if acc.size else np.zeros(nv, bool)

    turning = bool(turning_v[me])
    turning_around = bool((turning_v & around).any())
    lane_change = bool((lane_change_v & involved).any())
    yielding = bool((yielding_v & involved).any())
    hard_braking = bool((brake_v & involved).any())
    in_junction = bool(on_junction[:, me].any())

    if (turning or turning_around) and max_neighbours >= config.strong_neighbours:
        level = STRONG
    elif (
        max_neighbours >= config.moderate_neighbours
        or turning or turning_around or lane_change or yielding or hard_braking or in_junction
    ):
        level = MODERATE
    else:
        level = SLIGHT
    return LabelResult(level, max_neighbours, turning, turning_around, lane_change, yielding, hard_braking, in_junction)


def label_level(history: HistoryBuffer, lanes: LaneMap, vehicle_id: int, t_start: int, t_end: int,
                config: LabelConfig = DEFAULT_LABELS) -> int:
    """Just the level (0 slight, 1 moderate, 2 strong) of `label_vehicle`."""
    return label_vehicle(history, lanes, vehicle_id, t_start, t_end, config).level
