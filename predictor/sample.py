"""The scene sample: the one contract between `sim` (which writes it) and `predictor`.

A sample is a 5 s window (HISTORY_STEPS + FUTURE_STEPS at 10 Hz) around one focal
vehicle, world frame, float32 unless said (DESIGN.md section 2):

| key             | shape            | meaning                                              |
|-----------------|------------------|------------------------------------------------------|
| `agent_pos`     | [N, T, 2]        | positions; T = 50 in datasets (history 0-19, future 20-49), T = 20 in closed loop |
| `agent_heading` | [N, T]           | headings [rad]                                       |
| `agent_valid`   | [N, T] bool      | observed at that step                                |
| `agent_size`    | [N, 2]           | length, width [m]                                    |
| `agent_type`    | [N] int64        | vehicle class (AGENT_TYPES)                          |
| `agent_id`      | [N] int64        | stable vehicle id within the episode                 |
| `focal`         | [] int64         | index of the focal vehicle                           |
| `ego`           | [] int64         | index of the ego vehicle, -1 if absent               |
| `lane_start`    | [L, 2]           | lane centre-line segment start point                 |
| `lane_vec`      | [L, 2]           | segment vector (end - start)                         |
| `lane_attr`     | [L, LANE_ATTR_DIM] | LANE_ATTRS columns                                 |
| `level`         | [] int64         | interaction label of the focal vehicle: 0/1/2        |
| `scene`         | str              | scenario name (provenance)                           |
| `seed`, `t0`    | [] int64         | episode seed, window start step (provenance)         |

Positions and headings at invalid steps are 0 and must be ignored. The ego is an
ordinary agent here; nothing tells the predictor which agent it is.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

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
LANE_KEYS = ("lane_start", "lane_vec", "lane_attr")
SCALAR_KEYS = ("focal", "ego", "level", "seed", "t0")
ARRAY_KEYS = AGENT_KEYS + LANE_KEYS + SCALAR_KEYS


class SampleError(ValueError):
    """A sample that breaks the contract; the message names the field and the fix."""


def validate_sample(sample: Mapping[str, Any], steps: int | None = None) -> None:
    """Check shapes, dtypes and finiteness of a sample; raise SampleError naming the problem.

    `steps` is the expected T (50 for dataset samples, 20 for closed-loop scenes); None
    accepts either. Non-finite values at *valid* steps are rejected with the agent and
    step named, never passed on to a prediction.
    """
    missing = [k for k in AGENT_KEYS[:3] + LANE_KEYS + ("focal",) if k not in sample]
    if missing:
        raise SampleError(f"sample is missing {', '.join(missing)}; see predictor/sample.py for the keys")
    pos = np.asarray(sample["agent_pos"])
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise SampleError(f"agent_pos must be [N, T, 2], got shape {pos.shape}")
    n, t, _ = pos.shape
    if steps is not None and t != steps:
        raise SampleError(f"agent_pos has {t} steps, expected {steps}")
    if t not in (HISTORY_STEPS, TOTAL_STEPS):
        raise SampleError(f"agent_pos must have {HISTORY_STEPS} or {TOTAL_STEPS} steps, got {t}")
    for key, shape in (("agent_heading", (n, t)), ("agent_valid", (n, t))):
        if np.asarray(sample[key]).shape != shape:
            raise SampleError(f"{key} must have shape {shape}, got {np.asarray(sample[key]).shape}")
    if "agent_size" in sample and np.asarray(sample["agent_size"]).shape != (n, 2):
        raise SampleError(f"agent_size must have shape ({n}, 2), got {np.asarray(sample['agent_size']).shape}")
    lane_start = np.asarray(sample["lane_start"])
    num_lanes = lane_start.shape[0] if lane_start.ndim == 2 else -1
    for key, width in (("lane_start", 2), ("lane_vec", 2), ("lane_attr", LANE_ATTR_DIM)):
        arr = np.asarray(sample[key])
        if arr.ndim != 2 or arr.shape != (num_lanes, width):
            raise SampleError(f"{key} must be [L, {width}] with L = len(lane_start), got {arr.shape}")
        if not np.isfinite(arr).all():
            bad = int(np.argwhere(~np.isfinite(arr))[0][0])
            raise SampleError(f"{key} has a non-finite value at lane segment {bad}")
    focal = int(sample["focal"])
    if not 0 <= focal < n:
        raise SampleError(f"focal index {focal} out of range for {n} agents")
    valid = np.asarray(sample["agent_valid"]).astype(bool)
    heading = np.asarray(sample["agent_heading"])
    for name, arr in (("agent_pos", pos), ("agent_heading", heading)):
        finite = np.isfinite(arr) if arr.ndim == 2 else np.isfinite(arr).all(-1)
        bad = valid & ~finite
        if bad.any():
            agent, step = (int(i) for i in np.argwhere(bad)[0])
            agent_id = int(np.asarray(sample["agent_id"])[agent]) if "agent_id" in sample else agent
            raise SampleError(
                f"{name} is not finite for agent {agent} (id {agent_id}) at step {step}; "
                "mark the step invalid in agent_valid or fix the source"
            )


def history_only(sample: Mapping[str, Any]) -> dict[str, Any]:
    """The closed-loop view of a dataset sample: the same arrays cut to the history steps."""
    out = dict(sample)
    for key in ("agent_pos", "agent_heading", "agent_valid"):
        out[key] = np.asarray(sample[key])[:, :HISTORY_STEPS]
    return out
