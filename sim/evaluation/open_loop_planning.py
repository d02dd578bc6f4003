"""The open-loop planning check of paper Sec. 5.4.3 on dataset samples (`pioformer evaluate-planning`).

For each sample whose focal vehicle has its whole 3 s future: predict every agent from the
2 s history, plan for the focal vehicle from the predictions of the others (initial plan:
the focal vehicle's own top mode, as in closed loop), and compare the plan with what
really happened:
- plan ADE / FDE: distance of the planned positions to the focal vehicle's true future;
- min distance: the smallest box-to-box distance between the planned ego box and every
  other agent's true future box over the 3 s (overlap = 0, counted as a conflict);
and the same for the focal vehicle's top-mode prediction, to show what planning adds.

The reference line is chained from the sample's lane segments: the segment under the
focal vehicle (heading within LANE_MAX_HEADING_GAP_RAD), then successors whose start meets
the current end; at a branch the successor nearest to the focal vehicle's own top-mode
prediction is taken (no ground truth is used to pick it). The planner is configured as in
closed loop (sim.loop.policies.closed_loop_config.planner_config).
"""
from __future__ import annotations

import time
from typing import Any

import numpy as np

from predictor.sample import FUTURE_STEPS, HISTORY_STEPS, LANE_ATTRS, STEP_S, history_only
from sim.errors import ArgumentError
from motion.polyline import project_on_segments
from sim.scene.process import fix_threads

#: A lane segment can carry the focal vehicle if it passes this close [m] ...
LANE_MAX_DISTANCE_M = 3.0
#: ... with a direction within this angle of the vehicle's heading [rad].
LANE_MAX_HEADING_GAP_RAD = np.pi / 4
#: Consecutive segments meet within this distance [m] and turn by at most this angle [rad].
LANE_JOIN_TOLERANCE_M = 0.3
LANE_MAX_TURN_RAD = np.pi / 3
#: Reference line length ahead of the vehicle: the 3 s horizon at this speed plus a margin [m].
REFERENCE_SPEED_MPS = 40.0
REFERENCE_MARGIN_M = 20.0
#: Segments chained backwards behind the vehicle.
BACKWARD_SEGMENTS = 3
DEFAULT_SAMPLES = 200
_SPEED_COL = LANE_ATTRS.index("speed_limit")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-9)


def reference_from_segments(lane_start: np.ndarray, lane_vec: np.ndarray, lane_attr: np.ndarray,
                            xy: np.ndarray, heading: float, guide: np.ndarray | None,
                            ahead_m: float) -> tuple[np.ndarray, np.ndarray] | None:
    """(points [P, 2], speed limit [P]) of the lane line through xy, or None if no lane carries it."""
    start = np.asarray(lane_start, np.float64)
    vec = np.asarray(lane_vec, np.float64)
    if len(start) == 0:
        return None
    end = start + vec
    direction = _unit(vec)
    t, dist = project_on_segments(np.asarray(xy, np.float64), start, vec)
    aligned = (direction @ np.array([np.cos(heading), np.sin(heading)])) >= np.cos(LANE_MAX_HEADING_GAP_RAD)
    ok = aligned & (dist <= LANE_MAX_DISTANCE_M)
    if not ok.any():
        return None
    current = int(np.flatnonzero(ok)[np.argmin(dist[ok])])
    chain = [current]
    length = float(np.linalg.norm(vec[current])) * (1.0 - t[current])
    while length < ahead_m:
        c = chain[-1]
        nxt = np.flatnonzero((np.linalg.norm(start - end[c], axis=1) <= LANE_JOIN_TOLERANCE_M)
                             & (direction @ direction[c] >= np.cos(LANE_MAX_TURN_RAD)))
        nxt = [n for n in nxt if n not in chain]
        if not nxt:
            break
        if len(nxt) > 1 and guide is not None:
            gap = [np.linalg.norm(guide - end[n], axis=1).min() for n in nxt]
            chosen = int(nxt[int(np.argmin(gap))])
        else:
            chosen = int(nxt[0])
        chain.append(chosen)
        length += float(np.linalg.norm(vec[chosen]))
    for _ in range(BACKWARD_SEGMENTS):
        c = chain[0]
        prev = np.flatnonzero((np.linalg.norm(end - start[c], axis=1) <= LANE_JOIN_TOLERANCE_M)
                              & (direction @ direction[c] >= np.cos(LANE_MAX_TURN_RAD)))
        prev = [p for p in prev if p not in chain]
        if not prev:
            break
        chain.insert(0, int(prev[0]))
    points = np.vstack([start[chain], end[chain[-1]][None]])
    speed = np.append(np.asarray(lane_attr, np.float64)[chain, _SPEED_COL], lane_attr[chain[-1], _SPEED_COL])
    return points, speed


def _box_distance_over_time(plan: np.ndarray, ego_size: np.ndarray, others: np.ndarray, others_heading: np.ndarray,
                            others_size: np.ndarray, valid: np.ndarray) -> float:
    """Min box distance between the plan states [T, 3+] and other agents' true boxes [M, T] where valid."""
    from motion.boxes import box_corners, box_distance

    if others.shape[0] == 0 or not valid.any():
        return float("inf")
    ego_boxes = box_corners(plan[:, :2], plan[:, 2], ego_size[0], ego_size[1])  # [T, 4, 2]
    o_boxes = box_corners(others, others_heading, others_size[:, None, 0], others_size[:, None, 1])  # [M, T, 4, 2]
    d = box_distance(np.broadcast_to(ego_boxes[None], o_boxes.shape), o_boxes)  # [M, T]
    return float(np.where(valid, d, np.inf).min())


def evaluate_sample(sample: dict, predictor, planner) -> dict[str, Any] | None:
    """The check on one sample; None if no lane carries the focal vehicle."""
    from planner import PlanningInput

    f = int(sample["focal"])
    pos = np.asarray(sample["agent_pos"], np.float64)
    heading = np.asarray(sample["agent_heading"], np.float64)
    valid = np.asarray(sample["agent_valid"], bool)
    size = np.asarray(sample["agent_size"], np.float64)
    h = HISTORY_STEPS - 1
    if not valid[f, h - 1]:
        return None
    scene = history_only(sample)
    t0 = time.perf_counter()
    pred = predictor.predict(scene)
    t_pred = time.perf_counter() - t0
    if not pred.predicted[f]:
        return None
    top = np.asarray(pred.top_mode(f), np.float64)[:FUTURE_STEPS]
    speed = float(np.linalg.norm(pos[f, h] - pos[f, h - 1]) / STEP_S)
    ref = reference_from_segments(sample["lane_start"], sample["lane_vec"], sample["lane_attr"], pos[f, h],
                                  float(heading[f, h]), top, REFERENCE_SPEED_MPS * FUTURE_STEPS * STEP_S + REFERENCE_MARGIN_M)
    if ref is None:
        return None
    others = np.flatnonzero(np.asarray(pred.predicted, bool) & (np.arange(len(pos)) != f))
    inp = PlanningInput(
        ego_state=np.array([pos[f, h, 0], pos[f, h, 1], heading[f, h], speed]), ego_size=(size[f, 0], size[f, 1]),
        reference_line=ref[0], speed_limit=ref[1],
        neighbour_traj=np.asarray(pred.traj[others], np.float64), neighbour_probs=np.asarray(pred.probs[others], np.float64),
        neighbour_size=size[others], initial_traj=top, neighbour_heading=heading[others, h],
    )
    planner.reset()
    plan = planner.plan(inp)
    truth = pos[f, HISTORY_STEPS:HISTORY_STEPS + FUTURE_STEPS]
    fut = slice(HISTORY_STEPS, HISTORY_STEPS + FUTURE_STEPS)
    rest = np.flatnonzero(np.arange(len(pos)) != f)
    o_pos, o_head, o_valid = pos[rest, fut], heading[rest, fut], valid[rest, fut]
    err_plan = np.linalg.norm(plan.states[:, :2] - truth, axis=1)
    err_top = np.linalg.norm(top - truth, axis=1)
    top_heading = np.arctan2(*np.diff(np.vstack([pos[f, h][None], top]), axis=0)[:, ::-1].T)
    top_states = np.column_stack([top, top_heading])
    d_plan = _box_distance_over_time(plan.states, size[f], o_pos, o_head, size[rest], o_valid)
    d_top = _box_distance_over_time(top_states, size[f], o_pos, o_head, size[rest], o_valid)
    return {
        "level": int(sample["level"]), "scene": str(sample["scene"]),
        "plan_ade_m": float(err_plan.mean()), "plan_fde_m": float(err_plan[-1]),
        "top_ade_m": float(err_top.mean()), "top_fde_m": float(err_top[-1]),
        "plan_min_distance_m": d_plan, "top_min_distance_m": d_top,
        "plan_conflict": d_plan <= 0.0, "top_conflict": d_top <= 0.0,
        "fallback": plan.fallback is not None, "plan_time_ms": plan.solve_time_s * 1e3, "predict_time_ms": t_pred * 1e3,
    }


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    from sim.evaluation.aggregate import mean, rate

    out: dict[str, Any] = {"samples": len(rows)}
    for key in ("plan_ade_m", "plan_fde_m", "top_ade_m", "top_fde_m", "plan_time_ms", "predict_time_ms"):
        out[key] = mean(r[key] for r in rows).as_dict()
    for key in ("plan_min_distance_m", "top_min_distance_m"):
        out[key] = mean(r[key] if np.isfinite(r[key]) else None for r in rows).as_dict()
    for key in ("plan_conflict", "top_conflict", "fallback"):
        out[key] = rate(r[key] for r in rows).as_dict()
    return out


def _predictor(kind: str):
    from sim.loop.policies.predictors import PREDICTOR_KINDS, build_predictor

    if kind not in PREDICTOR_KINDS:
        raise ArgumentError(f"--predictor {kind!r} is unknown; choose from {', '.join(PREDICTOR_KINDS)}")
    return build_predictor(kind)


def evaluate_planning(data: str, split: str, samples: int, kinds: list[str]) -> dict[str, Any]:
    """The check on `samples` samples with a complete focal future, evenly spread over `split` of
    dataset folder `data`, for each predictor kind; overall, per scene and per level."""
    from planner import Planner
    from predictor.data import focal_complete, load_split

    from sim.loop.policies.closed_loop_config import planner_config

    fix_threads()
    if samples < 1:
        raise ArgumentError(f"--samples must be >= 1, got {samples}")
    predictors = {k: _predictor(k) for k in kinds}  # fail early on a missing checkpoint
    split_samples = load_split(data, split)
    complete = focal_complete(split_samples)
    # Evenly spread over the split (its shards are ordered by scene), deterministic.
    picks = np.unique(np.linspace(0, len(complete) - 1, min(samples, len(complete))).round().astype(int))
    chosen = [split_samples[complete[i]] for i in picks] if complete else []
    if not chosen:
        raise ArgumentError(f"{data} split {split!r} has no sample with a complete focal future")
    planner = Planner(planner_config())  # the closed loop's planner configuration
    result: dict[str, Any] = {"data": str(data), "split": split, "predictors": {}}
    for kind, predictor in predictors.items():
        rows = [r for r in (evaluate_sample(s, predictor, planner) for s in chosen) if r is not None]
        entry = summarise(rows)
        entry["skipped_no_lane"] = len(chosen) - len(rows)
        entry["by_scene"] = {scene: summarise([r for r in rows if r["scene"] == scene])
                             for scene in sorted({r["scene"] for r in rows})}
        entry["by_level"] = {str(level): summarise([r for r in rows if r["level"] == level])
                             for level in sorted({r["level"] for r in rows})}
        result["predictors"][kind] = entry
    return result
