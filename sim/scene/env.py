"""A scenario + seed -> a live highway-env scene at 10 Hz, with stable vehicle ids and our own history.

`SceneEnv` wraps one highway-env environment:

* built from `Scenario.env_config()` (10 Hz simulation and policy, continuous-action ego),
  with the reward, the info dict and the Kinematics observation overridden (we read
  `road.vehicles` directly; merge/roundabout rewards crash with `ContinuousAction`);
* every vehicle gets a stable integer id from our own counter the first time it is seen
  (never Python's `id()`, which is reused after objects are freed);
* a `HistoryBuffer` records every vehicle at every step (step 0 is the state after reset);
  vehicles that appear later or vanish (intersection) are invalid at those steps;
* the ego can be switched between highway-env's `IDMVehicle` following the scenario's route
  (`make_ego_idm`, used by datasets, the first 2 s of closed loop and the `idm` policy) and a
  plain kinematic `Vehicle` driven by normalised continuous actions (`make_ego_controlled`);
  the ego keeps its id across the switch;
* every road our scenes build carries realistic lane speed limits before its vehicles are placed
  (sim/scene/lanes.py `assign_speed_limits`: highway-env's own where it sets one, 50 km/h on the
  roundabout's approaches, the road-design curve speed on the ring and the junctions' turns), so
  background traffic, the ego's IDM, every policy and the metrics read the same limits;
* no reversing: after every `road.step(dt)` of our scenes each vehicle's speed is
  clamped at 0, so v <- max(0, v + a dt) while the position update of that step (which uses
  the old, non-negative speed) is highway-env's own (`SpeedClamp`); the clamp lives on our
  road objects only, highway-env's `Road` and `Vehicle` classes are untouched;
* a scenario's `behaviour_mix` replaces a seeded share of the background vehicles, the first
  time each is seen, by other highway-env behaviour classes (Aggressive / Defensive drivers);
* with `traffic="reactive"` every background IDM vehicle, the first time it is seen, becomes its
  reactive variant (sim/scene/reactive_traffic.py: IDM along its route, braking for anything in its
  path, the ego included); the default traffic mode leaves highway-env's behaviour models as they are;
* process-wide state highway-env mutates (the IDM class constants the intersection scene
  rewrites) is restored around every reset and step (`ClassConstantGuard`), so scenes built in
  one process do not leak into each other.

Typical use::

    env = SceneEnv(get_scenario("roundabout"), seed=3)
    env.reset()
    env.make_ego_idm()
    for _ in range(50):
        env.step(None)            # every vehicle, ego included, on highway-env's models
    env.history.positions(env.ego_id)  # [steps, 2]
"""
from __future__ import annotations

import copy
import importlib
import os
import zlib
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Iterator

import numpy as np

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402,F401  (registers the env ids)
from highway_env.vehicle.behavior import IDMVehicle  # noqa: E402
from highway_env.vehicle.kinematics import Vehicle  # noqa: E402

from scenarios.types import FREQUENCY_HZ, Scenario  # noqa: E402

from motion.angles import wrap_angle  # noqa: E402
from sim.scene.closest_lane import install_closest_lane_lookup  # noqa: E402
from sim.scene.constant_speed_prediction import install_constant_speed_prediction  # noqa: E402
from sim.scene.neighbour_vehicles import install_neighbour_search  # noqa: E402
from sim.scene.priority_rule import install_priority_rule  # noqa: E402
from sim.scene.lanes import LaneMap, LaneIndex, assign_speed_limits, sample_lane  # noqa: E402
from sim.scene.route import EgoRoute, lane_speed_limit  # noqa: E402
from sim.scene.reactive_traffic import ReactiveTraffic, make_reactive  # noqa: E402
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, REACTIVE_TRAFFIC, check_traffic_mode  # noqa: E402
from sim.scene.state import VehicleState  # noqa: E402

#: Attribute set on every highway-env vehicle object: our stable integer id.
ID_ATTR = "_pioformer_id"
#: Attribute set on a vehicle the first time its speed is clamped at 0.
CLAMPED_ATTR = "_pioformer_speed_clamped"
#: The lowest speed any vehicle of our scenes drives at [m/s] (no reversing).
MIN_SPEED_MPS = 0.0
_EMPTY_OBS = np.zeros((1, 1), dtype=np.float32)


# --------------------------------------------------------------------------- process-state guard
def _all_subclasses(cls: type) -> list[type]:
    out, stack = [], [cls]
    while stack:
        c = stack.pop()
        out.append(c)
        stack.extend(c.__subclasses__())
    return out


def _is_constant(name: str, value: Any) -> bool:
    return name.isupper() and not callable(value) and not isinstance(value, (classmethod, staticmethod, property))


class ClassConstantGuard:
    """Snapshots and restores the upper-case class constants of `Vehicle` and all its subclasses.

    highway-env's intersection writes `DISTANCE_WANTED`, `COMFORT_ACC_MAX`, `COMFORT_ACC_MIN`
    onto the background vehicle class for the whole process. `SceneEnv` applies the pristine
    values before each reset, captures the scene's own values after it, and applies those
    around each of its steps, restoring the pristine ones afterwards.
    """

    Snapshot = dict  # {class: {name: value}}

    @staticmethod
    def snapshot() -> "ClassConstantGuard.Snapshot":
        snap: dict[type, dict[str, Any]] = {}
        for cls in _all_subclasses(Vehicle):
            snap[cls] = {k: copy.deepcopy(v) for k, v in vars(cls).items() if _is_constant(k, v)}
        return snap

    @staticmethod
    def apply(snap: "ClassConstantGuard.Snapshot") -> None:
        for cls in _all_subclasses(Vehicle):
            saved = snap.get(cls)
            current = [k for k, v in vars(cls).items() if _is_constant(k, v)]
            if saved is None:  # a class defined after the snapshot: leave it alone
                continue
            for name in current:
                if name not in saved:
                    delattr(cls, name)
            for name, value in saved.items():
                setattr(cls, name, value)


#: highway-env's class constants as imported, before any env touched them.
PRISTINE_CONSTANTS = ClassConstantGuard.snapshot()


# --------------------------------------------------------------------------- no reversing
class SpeedClamp:
    """No reversing on one highway-env road: after each `road.step(dt)`, v <- max(0, v).

    highway-env's explicit Euler step moves a vehicle with its old speed and then sets
    v += a dt, with `Vehicle.MIN_SPEED` = -40 m/s, so IDM braking takes slow cars below 0.
    Clamping right after the step gives exactly v <- max(0, v + a dt), positions unchanged.
    Installed as an instance attribute of our road (never on highway-env's `Road` class).

    events: (vehicle, simulation step) pairs clamped, i.e. steps at which a vehicle would have
    reversed; vehicles: distinct vehicles clamped at least once.
    """

    def __init__(self, road) -> None:
        self.events = 0
        self.vehicles = 0
        self._road = road
        self._road_step = road.step
        road.step = self.step

    def step(self, dt: float) -> None:
        self._road_step(dt)
        for vehicle in self._road.vehicles:
            if vehicle.speed < MIN_SPEED_MPS:
                vehicle.speed = MIN_SPEED_MPS
                self.events += 1
                if not getattr(vehicle, CLAMPED_ATTR, False):
                    setattr(vehicle, CLAMPED_ATTR, True)
                    self.vehicles += 1


def _road_of(env):
    return env.__dict__.get("road")


#: highway-env scenes (env classes, their subclasses included) built up: lanes highway-env leaves at
#: its constructor's speed limit get the urban one (sim/scene/lanes.py `assign_speed_limits`).
URBAN_ENV_CLASSES = ("RoundaboutEnv",)
#: Set on a road network once its lanes carry our speed limits (a forked env shares the network).
SPEED_LIMITS_ATTR = "_pioformer_speed_limits"


def _set_road(env, road) -> None:
    """Every road our env builds (in reset, before its vehicles are placed) gets our lanes' speed
    limits (once per network) and a `SpeedClamp`."""
    env.__dict__["road"] = road
    if road is not None and not getattr(road.network, SPEED_LIMITS_ATTR, False):
        urban = any(cls.__name__ in URBAN_ENV_CLASSES for cls in type(env).__mro__)
        assign_speed_limits(road.network, urban)
        setattr(road.network, SPEED_LIMITS_ATTR, True)
    env.__dict__["speed_clamp"] = SpeedClamp(road) if road is not None else None


def behaviour_class(path: str) -> type:
    """The highway-env vehicle class at a dotted path (e.g. `...behavior.AggressiveVehicle`)."""
    module, _, name = path.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        raise ValueError(f"behaviour class {path!r} cannot be imported: use a dotted path such as "
                         f"'highway_env.vehicle.behavior.AggressiveVehicle'") from None
    if not (isinstance(cls, type) and issubclass(cls, IDMVehicle)):
        raise ValueError(f"behaviour class {path!r} is not a highway-env IDMVehicle subclass")
    return cls


# --------------------------------------------------------------------------- history buffer
class HistoryBuffer:
    """Every vehicle at every step of one episode, indexed [step, vehicle id].

    Arrays grow on demand. Step 0 is the state after reset; step k the state after k env steps.
    At steps where a vehicle is absent (not yet spawned, removed) `valid` is False and the
    other fields are 0 / -1.
    """

    def __init__(self, steps: int = 256, vehicles: int = 64) -> None:
        self.num_steps = 0
        self.num_vehicles = 0
        self._alloc(steps, vehicles)

    def _alloc(self, steps: int, vehicles: int) -> None:
        self.pos = np.zeros((steps, vehicles, 2), np.float64)
        self.heading = np.zeros((steps, vehicles), np.float64)
        self.speed = np.zeros((steps, vehicles), np.float64)
        self.lane = np.full((steps, vehicles), -1, np.int32)  #: LaneMap code of `lane_index`
        self.target_lane = np.full((steps, vehicles), -1, np.int32)  #: code of `target_lane_index`
        self.on_road = np.zeros((steps, vehicles), bool)
        self.crashed = np.zeros((steps, vehicles), bool)
        self.yielding = np.zeros((steps, vehicles), bool)
        self.valid = np.zeros((steps, vehicles), bool)
        self.size = np.zeros((vehicles, 2), np.float64)  #: length, width per vehicle id
        self.is_ego = np.zeros((steps, vehicles), bool)

    _STEP_FIELDS = ("pos", "heading", "speed", "lane", "target_lane", "on_road", "crashed", "yielding", "valid", "is_ego")

    def _grow(self, steps: int, vehicles: int) -> None:
        cap_t, cap_v = self.valid.shape
        if steps <= cap_t and vehicles <= cap_v:
            return
        new_t, new_v = max(cap_t, steps), max(cap_v, vehicles)
        if steps > cap_t:
            new_t = max(new_t, 2 * cap_t)
        if vehicles > cap_v:
            new_v = max(new_v, 2 * cap_v)
        old = {name: getattr(self, name) for name in self._STEP_FIELDS + ("size",)}
        self._alloc(new_t, new_v)
        for name in self._STEP_FIELDS:
            getattr(self, name)[:cap_t, :cap_v] = old[name]
        self.size[:cap_v] = old["size"]

    def record(self, vehicles: list, ids: list[int], lane_codes: list[int], target_codes: list[int], ego_id: int) -> None:
        """Append one step: the vehicles present now (all others are invalid at this step)."""
        t = self.num_steps
        top = max(ids) + 1 if ids else 0
        self._grow(t + 1, max(top, self.num_vehicles))
        self.num_vehicles = max(self.num_vehicles, top)
        if not ids:
            self.num_steps += 1
            return
        idx = np.asarray(ids, np.int64)
        self.pos[t, idx] = [v.position for v in vehicles]
        self.heading[t, idx] = [v.heading for v in vehicles]
        self.speed[t, idx] = [v.speed for v in vehicles]
        self.lane[t, idx] = lane_codes
        self.target_lane[t, idx] = target_codes
        self.on_road[t, idx] = [v.on_road for v in vehicles]
        self.crashed[t, idx] = [v.crashed for v in vehicles]
        self.yielding[t, idx] = [bool(getattr(v, "is_yielding", False)) for v in vehicles]
        self.valid[t, idx] = True
        self.size[idx] = [(v.LENGTH, v.WIDTH) for v in vehicles]
        if ego_id >= 0:
            self.is_ego[t, ego_id] = True
        self.num_steps += 1

    # Convenience views (copies are not made; slice further as needed).
    def positions(self, vehicle_id: int) -> np.ndarray:
        """[num_steps, 2] positions of one vehicle (0 where invalid)."""
        return self.pos[: self.num_steps, vehicle_id]

    def first_crash_step(self) -> int | None:
        """The first step at which any vehicle is crashed, or None."""
        crashed = self.crashed[: self.num_steps, : self.num_vehicles].any(axis=1)
        hits = np.flatnonzero(crashed)
        return int(hits[0]) if hits.size else None


# --------------------------------------------------------------------------- controls
@dataclass(frozen=True)
class ControlBounds:
    """The continuous ego's physical control ranges (highway-env's ContinuousAction)."""

    acceleration_range: tuple[float, float]  #: [m/s^2]
    steering_range: tuple[float, float]  #: front-wheel angle [rad]

    def to_normalised(self, acceleration: float, steering: float) -> np.ndarray:
        """Physical (a [m/s^2], delta [rad]) -> the [-1, 1] action `SceneEnv.step` takes (clipped)."""
        (a0, a1), (s0, s1) = self.acceleration_range, self.steering_range
        return np.clip(
            np.array([2.0 * (acceleration - a0) / (a1 - a0) - 1.0, 2.0 * (steering - s0) / (s1 - s0) - 1.0]),
            -1.0,
            1.0,
        )

    def to_physical(self, action: np.ndarray) -> tuple[float, float]:
        """The inverse of `to_normalised` (for logging)."""
        (a0, a1), (s0, s1) = self.acceleration_range, self.steering_range
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        return float(a0 + (a[0] + 1.0) * 0.5 * (a1 - a0)), float(s0 + (a[1] + 1.0) * 0.5 * (s1 - s0))


# --------------------------------------------------------------------------- the scene
def make_raw_env(scenario: Scenario, render_mode: str | None = None):
    """The unwrapped highway-env environment for a scenario (no TimeLimit / checker wrappers)."""
    spec = gym.spec(scenario.env_id)
    creator = gym.envs.registration.load_env_creator(spec.entry_point)
    cls = _QUIET_CLASSES.get(creator)
    if cls is None:
        # The reward and the per-step info are not used; merge/roundabout rewards fail with a
        # continuous ego (already inside the constructor's reset), the intersection's cost time.
        cls = type(f"Quiet{creator.__name__}", (creator,), {
            "_reward": lambda self, action: 0.0,
            "_rewards": lambda self, action: {},
            "_info": lambda self, obs, action=None: {"speed": self.vehicle.speed, "crashed": self.vehicle.crashed},
            "road": property(_road_of, _set_road),
        })
        _QUIET_CLASSES[creator] = cls
    kwargs = dict(spec.kwargs or {})
    kwargs.update(config=scenario.env_config(), render_mode=render_mode)
    return cls(**kwargs)


_QUIET_CLASSES: dict = {}


class SceneEnv:
    """One highway-env scene for a scenario and an episode seed (see the module docstring)."""

    def __init__(self, scenario: Scenario, seed: int, render_mode: str | None = None,
                 traffic: str = DEFAULT_TRAFFIC, pruned_queries: bool = True) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        #: Whether highway-env's closest-lane, neighbour, ego-prediction and priority-rule
        #: queries go through the exact cheaper versions (closest_lane.py, neighbour_vehicles.py,
        #: constant_speed_prediction.py, priority_rule.py); False: highway-env's own (the same
        #: answers, slower).
        self.pruned_queries = bool(pruned_queries)
        #: The traffic mode (sim/scene/traffic_mode.py TRAFFIC_MODES).
        self.traffic = check_traffic_mode(traffic, "traffic")
        self.reactive_traffic: ReactiveTraffic | None = None  # installed on each reset's road
        ClassConstantGuard.apply(PRISTINE_CONSTANTS)
        self.env = make_raw_env(scenario, render_mode=render_mode)
        ClassConstantGuard.apply(PRISTINE_CONSTANTS)
        self._constants: dict | None = None
        self._next_id = 0
        self.history = HistoryBuffer(steps=max(scenario.steps + 2, 16))
        self.lanes: LaneMap | None = None
        self.step_index = 0
        self.ego_is_idm = False
        self.terminated = False
        self._mix = [(behaviour_class(path), share) for path, share in scenario.traffic.behaviour_mix]
        self._mix_rng: np.random.Generator | None = None  # seeded in reset

    # -- state guard
    @contextmanager
    def _scene_constants(self) -> Iterator[None]:
        ClassConstantGuard.apply(self._constants if self._constants is not None else PRISTINE_CONSTANTS)
        try:
            yield
        finally:
            ClassConstantGuard.apply(PRISTINE_CONSTANTS)

    # -- properties
    @property
    def road(self):
        """highway-env's `Road` (vehicles in `road.vehicles`, lanes in `road.network`)."""
        return self.env.road

    @property
    def ego(self):
        """The ego vehicle object (changes identity on `make_ego_idm` / `make_ego_controlled`)."""
        return self.env.vehicle

    @property
    def ego_id(self) -> int:
        return int(getattr(self.ego, ID_ATTR))

    @property
    def dt(self) -> float:
        return 1.0 / FREQUENCY_HZ

    def vehicle_id(self, vehicle) -> int:
        """Our stable id of a highway-env vehicle (assigned the first time it is seen)."""
        vid = getattr(vehicle, ID_ATTR, None)
        if vid is None:
            vid = self._next_id
            self._next_id += 1
            setattr(vehicle, ID_ATTR, vid)
        return vid

    @property
    def speed_clamp_events(self) -> int:
        """(vehicle, simulation step) pairs whose speed was clamped at 0 since reset (`SpeedClamp`)."""
        return int(self.env.speed_clamp.events)

    @property
    def speed_clamped_vehicles(self) -> int:
        """Distinct vehicles clamped at 0 at least once since reset."""
        return int(self.env.speed_clamp.vehicles)

    def vehicles_by_id(self) -> dict[int, Any]:
        """{id: vehicle} for the vehicles on the road now."""
        return {self.vehicle_id(v): v for v in self.road.vehicles}

    def vehicle_states(self) -> list[VehicleState]:
        """The state of every vehicle on the road now, in road order."""
        return [_state_of(vid, v) for vid, v in self.vehicles_by_id().items()]

    def ego_state(self) -> VehicleState:
        """The ego's state now."""
        return _state_of(self.ego_id, self.ego)

    @property
    def ego_lane_index(self) -> LaneIndex | None:
        """The lane highway-env places the ego on now."""
        return self.ego.lane_index

    def ego_lane_deviation(self) -> tuple[bool, float, float]:
        """(changing lanes, lateral offset from its lane's centre line [m], heading error to the lane [rad])
        of the ego now; changing lanes while highway-env's lane-change controller aims at another lane."""
        ego = self.ego
        lane = self.road.network.get_lane(ego.lane_index)
        s, r = lane.local_coordinates(ego.position)
        target = getattr(ego, "target_lane_index", ego.lane_index)
        return (tuple(target) != tuple(ego.lane_index), float(r),
                float(wrap_angle(ego.heading - lane.heading_at(s))))

    def ego_applied_control(self) -> np.ndarray:
        """[2] (acceleration, steering) highway-env's own ego model applied last step (NaN where none)."""
        act = getattr(self.ego, "action", None) or {}
        return np.array([act.get("acceleration", np.nan), act.get("steering", np.nan)], np.float64)

    def ego_route(self, adjacent_lanes: bool = True) -> EgoRoute:
        """The ego's route from its lane now to the scenario's destination (sim/scene/route.py)."""
        return EgoRoute(self.road.network, self.ego.lane_index, self.scenario.route.destination, adjacent_lanes)

    def lane_polylines(self, spacing: float) -> list[tuple[np.ndarray, float, float]]:
        """(centre line [n, 2] sampled every <= spacing m, width [m], speed limit [m/s]) of every lane of
        the road network."""
        return [(sample_lane(lane, spacing), float(lane.width_at(0.0)), lane_speed_limit(lane))
                for lane in self.road.network.lanes_list()]

    def control_bounds(self) -> ControlBounds:
        """The continuous ego's acceleration and steering ranges, to convert physical controls."""
        at = self.env.action_type
        return ControlBounds(
            acceleration_range=tuple(float(x) for x in at.acceleration_range),
            steering_range=tuple(float(x) for x in at.steering_range),
        )

    # -- episode
    def reset(self) -> None:
        """Reset to the seed's initial scene; record step 0."""
        ClassConstantGuard.apply(PRISTINE_CONSTANTS)
        try:
            self.env.reset(seed=self.seed)
            self._constants = ClassConstantGuard.snapshot()
        finally:
            ClassConstantGuard.apply(PRISTINE_CONSTANTS)
        self.env.observation_type.observe = lambda: _EMPTY_OBS  # we read road.vehicles directly
        if self.pruned_queries:
            install_closest_lane_lookup(self.road.network)  # highway-env's answers, fewer lanes measured
            install_neighbour_search(self.road)  # highway-env's answers, fewer vehicles projected
            install_priority_rule(self.road)  # highway-env's yielding, each vehicle predicted once a check
        self.reactive_traffic = ReactiveTraffic(self.road) if self.traffic == REACTIVE_TRAFFIC else None
        self._next_id = 0
        self.history = HistoryBuffer(steps=max(self.scenario.steps + 2, 16))
        self.lanes = LaneMap(self.road.network)
        self.step_index = 0
        self.ego_is_idm = False
        self.terminated = False
        self._mix_rng = np.random.default_rng([self.seed, zlib.crc32(self.scenario.name.encode())])
        self._record()

    def step(self, action: np.ndarray | None = None) -> None:
        """Advance 0.1 s. `action`: [2] normalised (acceleration, steering) in [-1, 1] for the
        continuous ego, or None to let the road drive the ego (an IDM ego after `make_ego_idm`)."""
        if self.lanes is None:
            raise RuntimeError("SceneEnv.step called before reset()")
        if action is not None:
            if self.ego_is_idm:
                raise ValueError("the ego is an IDMVehicle: step(None), or make_ego_controlled() first")
            action = np.asarray(action, dtype=np.float64).reshape(2)
        with self._scene_constants():
            _, _, terminated, _, _ = self.env.step(action)
        self.terminated = self.terminated or bool(terminated)
        self.step_index += 1
        self._record()

    def _assign_behaviour(self, vehicle):
        """A vehicle seen for the first time: with the scenario's `behaviour_mix`, a seeded draw
        may replace it by another behaviour class at the same state. Returns the vehicle to keep."""
        if not self._mix or vehicle is self.ego:
            return vehicle
        u = float(self._mix_rng.random())
        for cls, share in self._mix:
            if u < share:
                if type(vehicle) is cls:
                    return vehicle
                with self._scene_constants():
                    new = cls.create_from(vehicle)
                vehicles = self.road.vehicles
                vehicles[vehicles.index(vehicle)] = new
                return new
            u -= share
        return vehicle

    def _record(self) -> None:
        # New vehicles (after reset; intersection spawns) get their behaviour and our id, in the
        # order highway-env lists them: deterministic for a seed.
        for v in list(self.road.vehicles):
            if getattr(v, ID_ATTR, None) is None:
                v = self._assign_behaviour(v)
                if self.reactive_traffic is not None and v is not self.ego:
                    make_reactive(v)
                self.vehicle_id(v)
        vehicles = list(self.road.vehicles)
        ids = [self.vehicle_id(v) for v in vehicles]
        code = self.lanes.code
        lane_codes = [code.get(v.lane_index, -1) for v in vehicles]
        target_codes = [code.get(getattr(v, "target_lane_index", None) or v.lane_index, -1) for v in vehicles]
        self.history.record(vehicles, ids, lane_codes, target_codes, self.vehicle_id(self.ego))

    def _replace_ego(self, new) -> None:
        old = self.ego
        setattr(new, ID_ATTR, self.vehicle_id(old))
        new.crashed = old.crashed
        vehicles = self.road.vehicles
        vehicles[vehicles.index(old)] = new
        self.env.controlled_vehicles = [new if v is old else v for v in self.env.controlled_vehicles]

    def make_ego_idm(self) -> None:
        """Replace the ego by an `IDMVehicle` at the same position, heading and speed, following the
        scenario's route (`plan_route_to(destination)`; highway and merge follow the road).
        Drive it with `step(None)`. The ego keeps its id."""
        old = self.ego
        target_speed = old.speed if old.speed > 1.0 else old.lane.speed_limit
        with self._scene_constants():
            new = IDMVehicle(self.road, np.array(old.position, dtype=float), heading=old.heading,
                             speed=old.speed, target_speed=target_speed)
            if self.scenario.route.destination is not None:
                new.plan_route_to(self.scenario.route.destination)
        self._replace_ego(new)
        self.ego_is_idm = True

    def make_ego_controlled(self) -> None:
        """Replace the ego by the action type's plain kinematic `Vehicle` at the same state, driven by
        `step(action)` with normalised continuous actions. The ego keeps its id."""
        old = self.ego
        new = self.env.action_type.vehicle_class(self.road, np.array(old.position, dtype=float),
                                                 heading=old.heading, speed=old.speed)
        if self.pruned_queries:
            install_constant_speed_prediction(new)  # highway-env's prediction, the road not copied
        self._replace_ego(new)
        self.ego_is_idm = False

    def remove_crashed(self) -> int:
        """Tow away the crashed background vehicles (the ego stays): they leave the road now, so
        from the next step on their tracks are invalid and nobody queues behind a wreck. Returns
        how many were removed. (highway-env's IDM traffic crashes in most roundabout and
        intersection episodes.)"""
        ego = self.ego
        kept = [v for v in self.road.vehicles if v is ego or not v.crashed]
        removed = len(self.road.vehicles) - len(kept)
        self.road.vehicles[:] = kept
        return removed

    def render(self) -> np.ndarray | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()

    def __enter__(self) -> "SceneEnv":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _state_of(vehicle_id: int, v) -> VehicleState:
    return VehicleState(
        vehicle_id=vehicle_id, x=float(v.position[0]), y=float(v.position[1]), heading=float(v.heading),
        speed=float(v.speed), length=float(v.LENGTH), width=float(v.WIDTH),
        crashed=bool(v.crashed), on_road=bool(v.on_road),
    )


def rollout_idm(scenario: Scenario, seed: int, steps: int | None = None) -> SceneEnv:
    """Reset, put the ego on IDM along its route and step `steps` (default: the scenario's length)."""
    env = SceneEnv(scenario, seed)
    env.reset()
    env.make_ego_idm()
    for _ in range(scenario.steps if steps is None else steps):
        env.step(None)
    return env
