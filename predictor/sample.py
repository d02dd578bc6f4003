"""The scene sample: the one contract between `sim` (which writes it) and `predictor`.

A sample is a 5 s window (HISTORY_STEPS + FUTURE_STEPS at 10 Hz) of one scene around its
centre vehicle (`focal`), world frame, float32 unless said. In a dataset the window holds
every vehicle near its centre, each with its own interaction label (`agent_level`); a
closed-loop scene is the 2 s history around the ego alone:

| key             | shape            | meaning                                              |
|-----------------|------------------|------------------------------------------------------|
| `agent_pos`     | [N, T, 2]        | positions; T = 50 in datasets (history 0-19, future 20-49), T = 20 in closed loop |
| `agent_heading` | [N, T]           | headings [rad]                                       |
| `agent_valid`   | [N, T] bool      | observed at that step                                |
| `agent_size`    | [N, 2]           | length, width [m]                                    |
| `agent_type`    | [N] int64        | vehicle class (AGENT_TYPES)                          |
| `agent_id`      | [N] int64        | stable vehicle id within the episode                 |
| `agent_level`   | [N] int64        | interaction label 0/1/2 of each scored agent, NO_LEVEL (-1) for the others (optional: absent, only the focal agent is scored, at `level`) |
| `focal`         | [] int64         | index of the centre (focal) vehicle                  |
| `ego`           | [] int64         | index of the ego vehicle, -1 if absent               |
| `lane_start`    | [L, 2]           | lane centre-line segment start point                 |
| `lane_vec`      | [L, 2]           | segment vector (end - start)                         |
| `lane_attr`     | [L, LANE_ATTR_DIM] | LANE_ATTRS columns                                 |
| `level`         | [] int64         | interaction label of the focal vehicle: 0/1/2 (NO_LEVEL: not scored) |
| `scene`         | str              | scenario name (provenance)                           |
| `seed`, `t0`    | [] int64         | episode seed, window start step (provenance)         |

Positions and headings at invalid steps are 0 and must be ignored. The ego is an
ordinary agent here; nothing tells the predictor which agent it is. A scored agent is one
with a label whose 30 future steps and last history step are all observed (`scored_rows`):
metrics count each scored agent of each sample once; training supervises every agent at its
observed future steps, scored or not.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from predictor.errors import SampleError

HISTORY_STEPS = 20
FUTURE_STEPS = 30
TOTAL_STEPS = HISTORY_STEPS + FUTURE_STEPS
NUM_MODES = 6
STEP_S = 0.1

#: Columns of `lane_attr`: categorical (is_intersection, turn_direction, forbidden,
#: priority) and continuous (speed_limit [m/s]).
LANE_ATTRS = ("is_intersection", "turn_direction", "forbidden", "speed_limit", "priority")
LANE_ATTR_DIM = len(LANE_ATTRS)
#: turn_direction codes.
TURN_NONE, TURN_LEFT, TURN_RIGHT = 0, 1, 2
#: Number of distinct values of each categorical lane attribute (priority is clipped).
LANE_ATTR_CARDINALITY = {"is_intersection": 2, "turn_direction": 3, "forbidden": 2, "priority": 4}
#: Agent classes. highway-env scenes hold cars only; the field exists for other sources.
AGENT_TYPES = ("vehicle",)

AGENT_KEYS = ("agent_pos", "agent_heading", "agent_valid", "agent_size", "agent_type", "agent_id")
#: The per-agent label array: required in dataset shards, optional in a sample.
AGENT_LEVEL_KEY = "agent_level"
#: The label of an agent that is not scored (and of a sample whose focal agent is not).
NO_LEVEL = -1
#: The labels an agent may carry: NO_LEVEL and the interaction levels 0 slight, 1 moderate, 2 strong.
LEVEL_VALUES = (NO_LEVEL, 0, 1, 2)
LANE_KEYS = ("lane_start", "lane_vec", "lane_attr")
SCALAR_KEYS = ("focal", "ego", "level", "seed", "t0")
ARRAY_KEYS = AGENT_KEYS + LANE_KEYS + SCALAR_KEYS


#: [m] largest coordinate a position or lane point may have: 1000 km is far beyond any scene, and
#: keeps every scene-centred distance exact in float32 and finite in float64 arithmetic.
MAX_ABS_COORDINATE = 1e9
#: dtype kinds accepted (numpy `dtype.kind`): coordinates and sizes int or float, `agent_valid` bool
#: (or 0 / 1 integers), indices and ids integers; never complex, object, str or bytes.
REAL_KINDS, VALID_KINDS, INTEGER_KINDS = "iuf", "biu", "iu"
_KIND_NAMES = {REAL_KINDS: "a float (or int)", VALID_KINDS: "a bool", INTEGER_KINDS: "an integer"}


def _array(sample: Mapping[str, Any], key: str, kinds: str = REAL_KINDS) -> np.ndarray:
    """sample[key] as an ndarray whose dtype kind is one of `kinds`, or SampleError."""
    try:
        arr = np.asarray(sample[key])
    except (ValueError, TypeError) as exc:  # ragged nested lists
        raise SampleError(f"sample field {key} is not a rectangular array ({exc}); expected a numeric ndarray") from None
    if arr.dtype.kind not in kinds:
        raise SampleError(f"sample field {key} has dtype {arr.dtype}; expected {_KIND_NAMES[kinds]} array")
    return arr


def _index(sample: Mapping[str, Any], key: str) -> int:
    """sample[key] as a Python int: an integer scalar (0-d), never a bool, float, str or array."""
    value = sample[key]
    arr = np.asarray(value) if not isinstance(value, (str, bytes)) else None
    if arr is None or arr.ndim != 0 or arr.dtype.kind not in INTEGER_KINDS:
        raise SampleError(f"sample field {key} is {value!r:.60} ({type(value).__name__}); expected an integer scalar")
    return int(arr)


def _check_shape(key: str, arr: np.ndarray, shape: tuple[int, ...], what: str) -> None:
    if arr.shape != shape:
        raise SampleError(f"sample field {key} has shape {arr.shape}; expected {what} = {shape}")


def first_bad_step(pos: np.ndarray, heading: np.ndarray, valid: np.ndarray) -> tuple[str, int, int] | None:
    """(field, agent row, step) of the first position [N, T, 2] or heading [N, T] that is not finite
    or beyond MAX_ABS_COORDINATE at a valid step (valid [N, T]); None when there is none."""
    for key, arr in (("agent_pos", pos), ("agent_heading", heading)):
        ok = np.abs(arr) <= MAX_ABS_COORDINATE  # False for NaN / inf too
        bad = valid & ~(ok.all(-1) if key == "agent_pos" else ok)
        if bad.any():
            row, step = np.argwhere(bad)[0]
            return key, int(row), int(step)
    return None


def first_bad_lane(lanes: Mapping[str, np.ndarray]) -> tuple[str, int] | None:
    """(field, segment) of the first lane value (LANE_KEYS) not finite or beyond MAX_ABS_COORDINATE."""
    for key in LANE_KEYS:
        bad = ~(np.abs(np.asarray(lanes[key])) <= MAX_ABS_COORDINATE)
        if bad.any():
            return key, int(np.argwhere(bad)[0][0])
    return None


def describe_value(value: Any) -> str:
    """'not finite' or 'beyond MAX_ABS_COORDINATE', with the value."""
    value = np.asarray(value)
    what = "is not finite" if not np.isfinite(value).all() else f"is beyond +-{MAX_ABS_COORDINATE:g} m"
    return f"{what} ({np.array2string(value, precision=3)})"


def check_finite_at_valid(sample: Mapping[str, Any], where: str = "sample") -> None:
    """Positions and headings finite (and |coordinate| <= MAX_ABS_COORDINATE) at every valid step,
    lanes everywhere; SampleError naming `where`, the field, agent and step. Invalid steps may hold
    anything. Vectorised: cheap enough for every closed-loop step and every training sample."""
    pos, heading = np.asarray(sample["agent_pos"]), np.asarray(sample["agent_heading"])
    found = first_bad_step(pos, heading, np.asarray(sample["agent_valid"], dtype=bool))
    if found is not None:
        key, agent, step = found
        agent_id = int(np.asarray(sample["agent_id"])[agent]) if "agent_id" in sample else agent
        raise SampleError(
            f"{where}: {key} of agent {agent} (id {agent_id}) at step {step}, a valid step, "
            f"{describe_value((pos if key == 'agent_pos' else heading)[agent, step])}; "
            "mark the step invalid in agent_valid or fix the source")
    lane = first_bad_lane(sample)
    if lane is not None:
        key, segment = lane
        raise SampleError(f"{where}: {key} {describe_value(np.asarray(sample[key])[segment])} at lane segment "
                          f"{segment}; expected finite values within +-{MAX_ABS_COORDINATE:g} m")


def validate_sample(sample: Mapping[str, Any], steps: int | None = None) -> None:
    """Check keys, dtypes, shapes, indices and finiteness of a sample; raise SampleError naming the problem.

    `steps` is the expected T (50 for dataset samples, 20 for closed-loop scenes); None
    accepts either. Non-finite values at *valid* steps are rejected with the agent and
    step named, never passed on to a prediction. Vectorised numpy only (it runs on every
    closed-loop prediction).
    """
    if not isinstance(sample, Mapping):
        raise SampleError(f"a sample must be a mapping of arrays (predictor/sample.py), got {type(sample).__name__}")
    missing = [k for k in AGENT_KEYS[:3] + LANE_KEYS + ("focal",) if k not in sample]
    if missing:
        raise SampleError(f"sample is missing {', '.join(missing)}; see predictor/sample.py for the keys")
    pos = _array(sample, "agent_pos")
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise SampleError(f"agent_pos must be [N, T, 2], got shape {pos.shape}")
    n, t, _ = pos.shape
    if steps is not None and t != steps:
        raise SampleError(f"agent_pos has {t} steps, expected {steps}")
    if t not in (HISTORY_STEPS, TOTAL_STEPS):
        raise SampleError(f"agent_pos must have {HISTORY_STEPS} or {TOTAL_STEPS} steps, got {t}")
    if n < 1:
        raise SampleError("agent_pos has no agents; a sample needs at least its focal agent")
    _check_shape("agent_heading", _array(sample, "agent_heading"), (n, t), "[N, T] of agent_pos")
    valid = _array(sample, "agent_valid", VALID_KINDS)
    _check_shape("agent_valid", valid, (n, t), "[N, T] of agent_pos")
    if valid.dtype.kind != "b" and not np.isin(valid, (0, 1)).all():
        raise SampleError(f"agent_valid has dtype {valid.dtype} with values other than 0 / 1; expected a bool array")
    for key, shape, kinds in (("agent_size", (n, 2), REAL_KINDS), ("agent_type", (n,), INTEGER_KINDS),
                              ("agent_id", (n,), INTEGER_KINDS)):
        if key in sample:
            _check_shape(key, _array(sample, key, kinds), shape, "[N, 2]" if key == "agent_size" else "[N]")
    lane_start = _array(sample, "lane_start")
    num_lanes = lane_start.shape[0] if lane_start.ndim == 2 else -1
    for key, width in (("lane_start", 2), ("lane_vec", 2), ("lane_attr", LANE_ATTR_DIM)):
        arr = lane_start if key == "lane_start" else _array(sample, key)
        if arr.ndim != 2 or arr.shape != (num_lanes, width):
            raise SampleError(f"{key} must be [L, {width}] with L = len(lane_start), got {arr.shape}")
    focal = _index(sample, "focal")
    if not 0 <= focal < n:
        raise SampleError(f"focal index {focal} out of range for {n} agents; expected 0 <= focal < {n}")
    for key in ("ego", "level", "seed", "t0"):
        if key in sample:
            _index(sample, key)
    if AGENT_LEVEL_KEY in sample:
        levels = _array(sample, AGENT_LEVEL_KEY, INTEGER_KINDS)
        _check_shape(AGENT_LEVEL_KEY, levels, (n,), "[N]")
        if not np.isin(levels, LEVEL_VALUES).all():
            bad = int(np.flatnonzero(~np.isin(levels, LEVEL_VALUES))[0])
            raise SampleError(f"{AGENT_LEVEL_KEY} of agent {bad} is {int(levels[bad])}; expected one of "
                              f"{LEVEL_VALUES} ({NO_LEVEL}: not scored)")
    check_finite_at_valid(sample)


def last_valid_index(valid: np.ndarray) -> np.ndarray:
    """[N] index of each row's last True step of `valid` [N agents, T steps] (0 for a row with none)."""
    valid = np.asarray(valid, bool)
    return valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)


def last_history_positions(sample: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """([N, 2] float64 position of each agent at its last valid history step, [N] bool whether it
    has one): where a window's or a crop's agents are selected, scored and counted from."""
    valid = np.asarray(sample["agent_valid"], bool)[:, :HISTORY_STEPS]
    last = last_valid_index(valid)
    pos = np.asarray(sample["agent_pos"], np.float64)[np.arange(valid.shape[0]), last]
    return pos, valid.any(axis=1)


def agent_levels(sample: Mapping[str, Any]) -> np.ndarray:
    """[N] int64 label of each agent: `agent_level`, or where a sample has none, `level` at the
    focal agent and NO_LEVEL elsewhere (a sample cut around one focal agent)."""
    if AGENT_LEVEL_KEY in sample:
        return np.asarray(sample[AGENT_LEVEL_KEY], np.int64)
    out = np.full(np.asarray(sample["agent_pos"]).shape[0], NO_LEVEL, np.int64)
    out[int(sample["focal"])] = int(sample.get("level", NO_LEVEL))
    return out


def scored_rows(sample: Mapping[str, Any]) -> np.ndarray:
    """[S] ascending rows of the sample's scored agents: labelled (not NO_LEVEL), observed at the
    last history step and at all FUTURE_STEPS future steps. Empty for a closed-loop scene."""
    valid = np.asarray(sample["agent_valid"], bool)
    if valid.shape[1] < TOTAL_STEPS:
        return np.zeros(0, np.int64)
    complete = valid[:, HISTORY_STEPS - 1:TOTAL_STEPS].all(1)
    return np.flatnonzero(complete & (agent_levels(sample) != NO_LEVEL))


def history_only(sample: Mapping[str, Any]) -> dict[str, Any]:
    """The closed-loop view of a dataset sample: the same arrays cut to the history steps."""
    out = dict(sample)
    for key in ("agent_pos", "agent_heading", "agent_valid"):
        out[key] = np.asarray(sample[key])[:, :HISTORY_STEPS]
    return out
