"""The planner configuration of the closed loop: the planner's defaults (planner/config.py) with the
closed loop's changes (`CLOSED_LOOP_PLANNER_OVERRIDES`) and a run's overrides (`planner_config`),
checked against what the loop can feed (`check_closed_loop`); DIPP's variant of it
(`dipp_planner_config`) and its contingency mode (`contingency_planner_config`); and the one perception range of every policy (`PerceptionConfig`).

Perception: every policy that plans on forecasts sees the vehicles within PERCEPTION_RANGE_M of
the ego, at least the stopping distance from the scenes' top speed (`stopping_distance_m`: 1 s of
reaction, then braking at 3 m/s^2; from highway-env's 30 m/s motorway limit, the highest lane
limit of any scene, 30 m + 150 m = 180 m). The learned predictors keep the 50 m crop they were
trained on (sim/data/extract.py CROP_RADIUS_M); the vehicles beyond it reach the policy as
constant-velocity forecasts (sim/loop/policies/predictors.py `forecasts_in_range`).

This module imports neither CasADi nor the planner at import time.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

from sim.errors import PlannerOverrideError, SimInputError

#: The braking the perception range must leave room for after the reaction time [m/s^2].
PERCEPTION_DECELERATION_MPS2 = 3.0
#: The reaction time before that braking starts [s].
PERCEPTION_REACTION_S = 1.0
#: The scenes' top speed [m/s]: the highest lane speed limit of any catalogue scene (highway-env's
#: motorway and merge, 30 m/s; sim/scene/lanes.py); tests check every scene against it.
SCENES_TOP_SPEED_MPS = 30.0


def stopping_distance_m(speed_mps: float, deceleration_mps2: float = PERCEPTION_DECELERATION_MPS2,
                        reaction_s: float = PERCEPTION_REACTION_S) -> float:
    """Distance [m] to a stop from `speed_mps`: `reaction_s` at that speed, then braking at `deceleration_mps2`
    (v t_r + v^2 / (2 b); 180 m from 30 m/s at 3 m/s^2 after 1 s)."""
    return float(speed_mps * reaction_s + speed_mps ** 2 / (2.0 * deceleration_mps2))


#: Every policy's perception range [m]: the stopping distance from the scenes' top speed (180 m).
PERCEPTION_RANGE_M = stopping_distance_m(SCENES_TOP_SPEED_MPS)


class PerceptionRangeError(SimInputError):
    """A perception range shorter than the stopping distance it must cover."""


@dataclass(frozen=True)
class PerceptionConfig:
    """How far every policy sees (see the module docstring); checked on construction."""

    #: Vehicles within this distance of the ego are forecast for the policy [m].
    range_m: float = PERCEPTION_RANGE_M
    #: The top speed the range must cover a stop from [m/s].
    top_speed_mps: float = SCENES_TOP_SPEED_MPS

    def __post_init__(self) -> None:
        check_perception_range(self.range_m, self.top_speed_mps)


def check_perception_range(range_m: float, top_speed_mps: float, field: str = "PerceptionConfig.range_m") -> None:
    """PerceptionRangeError, naming `field` and the fix, unless `range_m` [m] covers the stopping
    distance from `top_speed_mps` [m/s] (stopping_distance_m)."""
    needed = stopping_distance_m(top_speed_mps)
    if not (isinstance(range_m, (int, float)) and not isinstance(range_m, bool) and range_m >= needed):
        raise PerceptionRangeError(
            f"{field}={range_m!r} is below the stopping distance from the scenes' top speed: {needed:.0f} m from "
            f"{top_speed_mps:g} m/s ({PERCEPTION_REACTION_S:g} s of reaction, then {PERCEPTION_DECELERATION_MPS2:g} "
            f"m/s^2 of braking); set {field} to at least {needed:.0f} m")

#: Closed-loop changes to the planner's defaults (planner/config.py): nested dicts address
#: CostWeights / SafetyMargins / SolverSettings fields. Tuned with cv-planner on seeds 1000-1007,
#: never on the reported seeds 0-19. The planner's defaults accelerate at the +5 m/s^2 bound
#: towards the lane speed limit at takeover (0 of 20 episodes comfortable on seeds 1000-1003) and
#: swerve out of the lane around predicted cut-ins (9 of 20 off the road). An acceleration bound
#: of 2 m/s^2 and more lateral-acceleration and jerk weight made 14 of 15 comfortable; stiffer
#: lane keeping then cut off-road exits on highway-dense/intersection/roundabout from 6 to 1 of 24
#: at about the same collisions (4 vs 4) and 5-10 % less progress.
CLOSED_LOOP_PLANNER_OVERRIDES: dict[str, Any] = {
    "acceleration_range": (-4.0, 2.0),  # within nuPlan's comfort bounds (-4.05, 2.40 m/s^2); emergency stops brake harder
    "weights": {"lane_lateral": 3.5, "lane_heading": 4.0, "lateral_acceleration": 1.0, "jerk": 0.5},
    # Yields and the safety check for modes of p >= 0.15 rather than 0.1 (near uniform over K = 6
    # modes, 0.1 took in almost every mode): on tuning seeds 90000-90009 of the roundabout, emergency
    # stops 21 -> 10, lowest-impact steps 245 -> 115, collisions 1 -> 0.
    "conflicts": {"mode_probability_threshold": 0.15},
}


def _override_type_error(current: Any, value: Any) -> str | None:
    """What is wrong with JSON `value` as an override of a field now holding `current`; None if its type fits.

    The expected type is the field's current value's: a nested config takes an object, a tuple of
    names (starts) a list of names, a (min, max) pair a list of as many numbers, a bool a bool, an int an int, a float a number.
    """
    from dataclasses import is_dataclass

    def number(v: Any) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)

    if is_dataclass(current):
        return None if isinstance(value, Mapping) else "an object of its fields"
    if isinstance(current, tuple) and current and all(isinstance(c, str) for c in current):
        ok = isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value)
        return None if ok else "a list of names"
    if isinstance(current, tuple):
        ok = isinstance(value, (list, tuple)) and len(value) == len(current) and all(number(v) for v in value)
        return None if ok else f"a list of {len(current)} numbers"
    if isinstance(current, bool):
        return None if isinstance(value, bool) else "true or false"
    if isinstance(current, int):
        return None if isinstance(value, int) and not isinstance(value, bool) else "an integer"
    if isinstance(current, float):
        return None if number(value) else "a number"
    if isinstance(current, str):
        return None if isinstance(value, str) else "a string"
    return None if value is None or isinstance(value, (str, int, float)) else "a string, a number or null"


def check_closed_loop(config: Any) -> None:
    """PlannerOverrideError unless the planner can be fed by the closed loop: it plans over the
    predictor's future (FUTURE_STEPS steps of STEP_S), the steps highway-env takes."""
    import math

    from predictor.sample import FUTURE_STEPS, STEP_S

    if config.horizon_steps != FUTURE_STEPS:
        raise PlannerOverrideError(
            f"horizon_steps is {config.horizon_steps}; expected {FUTURE_STEPS}: the closed loop plans over the "
            f"predictor's {FUTURE_STEPS}-step future, which cannot feed another horizon")
    if not math.isclose(config.step_s, STEP_S):
        raise PlannerOverrideError(
            f"step_s is {config.step_s}; expected {STEP_S}: the closed loop steps highway-env and the "
            f"predictor's forecasts every {STEP_S} s")


def planner_config(overrides: Mapping[str, Any] | None = None):
    """The planner configuration of the closed loop: defaults, CLOSED_LOOP_PLANNER_OVERRIDES, then `overrides`.

    PlannerOverrideError (one line: the field, what was found, what is expected) for an unknown
    field, a value of the wrong type, a value PlannerConfig rejects, or a configuration the closed
    loop cannot feed (check_closed_loop).
    """
    from dataclasses import fields, is_dataclass, replace

    from planner import PlannerConfig

    def apply(obj: Any, changes: Mapping[str, Any], where: str) -> Any:
        names = {f.name for f in fields(obj)}
        updates = {}
        for key, value in changes.items():
            if key not in names:
                raise PlannerOverrideError(f"{where}{key} is not a field of the planner configuration; "
                                           f"expected one of {', '.join(sorted(names))}")
            current = getattr(obj, key)
            expected = _override_type_error(current, value)
            if expected is not None:
                raise PlannerOverrideError(f"{where}{key} is {value!r}; expected {expected}")
            if is_dataclass(current):
                updates[key] = apply(current, value, f"{where}{key}.")
            else:
                updates[key] = tuple(value) if isinstance(current, tuple) else value
        try:
            return replace(obj, **updates)
        except (TypeError, ValueError) as exc:  # PlannerConfig.__post_init__ names the field
            raise PlannerOverrideError(" ".join(str(exc).split())) from None

    config = apply(PlannerConfig(), CLOSED_LOOP_PLANNER_OVERRIDES, "")
    config = apply(config, overrides or {}, "")
    check_closed_loop(config)
    return config


def dipp_planner_config(config: Any = None) -> Any:
    """The closed-loop planner config (`config`, or `planner_config()` when None) with DIPP's safety
    selection (closest interactive neighbour ahead, its top mode, in the cost); everything else,
    the planner's own checks included, kept."""
    from dataclasses import replace

    from planner.config import SAFETY_DIPP_CLOSEST_AHEAD

    return replace(config if config is not None else planner_config(), safety_selection=SAFETY_DIPP_CLOSEST_AHEAD)


def contingency_planner_config(config: Any = None) -> Any:
    """The closed-loop planner config (`config`, or `planner_config()` when None) in the planner's
    contingency mode (planner/contingency_planner.py: one shared first segment, then a branch per
    scenario of the conflicting neighbours' modes), its ContingencySettings at their defaults;
    everything else, the planner's own checks included, kept."""
    from dataclasses import replace

    from planner.config import MODE_CONTINGENCY

    return replace(config if config is not None else planner_config(), mode=MODE_CONTINGENCY)
