"""Closed-loop metrics of one episode, computed from its log alone.

`episode_metrics(log)` returns a flat JSON-able dict. A value that cannot be computed
(e.g. no prediction with a full observed future) is None, never NaN, and the report
shows it as "n/a" with a count of missing episodes.

Definitions (nuPlan's where nuPlan has one; the rules themselves in sim/rules/):
- Ego collisions, their type, fault and energy: nuPlan's rules (sim/rules/collisions.py, applied
  to the log by sim/evaluation/collisions.py), with the ego's lane situation (straddling, off the
  drivable area) from sim/evaluation/road_compliance.py. `collision_*` describe the first;
  `collision_types` lists every collision's type; `at_fault_collision` is any at-fault one;
  `collision_lines` every collision's report line (sim/evaluation/collisions.COLLISION_LINES:
  a STOPPED_EGO collision with the ego's rear axle inside a junction's conflict area is
  STOPPED_IN_JUNCTION, "stopped in a junction"), `stopped_in_junction_collisions` their count.
- Road compliance over the policy phase, as nuPlan scores it: `drivable_area_ok` (no corner
  beyond sim/rules/drivable_area.EVALUATION_TOLERANCE_M off the lanes, highway-env's `on_road`
  never down), `driving_direction_score` (sim/rules/driving_direction.py: 1 / 0.5 / 0 by the
  distance driven against the lane direction in any 1 s window), `speed_limit_compliance`
  (sim/rules/speed_limit.py; None for logs without speed limits).
- Background crashes: vehicles other than the ego and its collision partner whose
  `crashed` flag gets set; reported, never charged to the policy.
- Min TTC the nuPlan way (sim/rules/ttc.py): at each policy step, the ego and nuPlan's agent set
  (ahead of the ego's rear axle within 30 degrees; while the ego is not within one lane or
  connected lanes, or its rear axle is in a junction's conflict area, every agent not behind it)
  projected at constant velocity (heading and speed held) in TTC_STEP_S steps below
  TTC_HORIZON_S; the TTC with a vehicle is the first projected time at which the oriented boxes
  intersect. A vehicle the ego collided with drops out from that step on; a step with an
  at-fault collision has TTC 0 (nuPlan). `min_ttc_s` is capped at TTC_HORIZON_S (= no collision
  course); `ttc_ok` is min TTC > TTC_BOUND_S.
- Comfort: nuPlan's six checks on the ego's logged states over the policy phase
  (signals, filters and bounds in sim/rules/comfort.py), the filters run from FILTER_REACH
  warm-up states before the takeover so that the judged signals carry no edge effect there.
  Each state carries, as nuPlan's do, the acceleration the ego realised over the step into it
  (`ego_realised` of the log): longitudinal, and lateral = speed x yaw rate of that step.
  `comfort_source` names what was filtered: "realised_acceleration", or "speed_derivative" for
  logs without realised accelerations (format 1 and 2), whose raw accelerations are derivatives
  of the logged speed and heading (more lenient on steps, sim/rules/comfort.py).
- Progress: the ego's arc length along its route over the policy phase (`progress_m`) and the CLS
  reference for it (`reference_progress_m`: free flow along the route at the lanes' speed limits
  from the takeover state, sim/evaluation/progress_reference.py).
- Online prediction error: every logged prediction of a non-ego vehicle whose next
  T steps are all in the log; minFDE over modes, minADE of that same mode (the rule is
  predictor.metrics.per_agent_metrics), and the top-probability mode's ADE/FDE.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from motion.boxes import box_corners, box_distance
from motion.comfort_bounds import MAX_LON_ACCEL, MIN_LON_ACCEL
from motion.polyline import polyline_arclength, polyline_length, project_on_polyline
from predictor.metrics import per_agent_metrics
from sim.evaluation.collisions import Collision, after_takeover as _after_takeover, collision_line, ego_collisions
from sim.evaluation.progress_reference import episode_reference_progress
from sim.evaluation.road_compliance import RoadOccupancy, road_occupancy
from sim.loop.episode_log import NO_PLAN, SOLVER_PLAN, EpisodeLog
from sim.loop.policies.planner_based import CONTINGENCY_EVENT
from sim.rules.comfort import (ABS_BOUNDS, COMFORT_CHECKS, FILTER_REACH, MIN_STATES, comfort_extremes,
                               comfort_passes, comfort_signals, comfort_signals_from_acceleration)
from sim.rules.driving_direction import driving_direction_score
from sim.rules.speed_limit import speed_limit_compliance
from sim.rules.ttc import TTC_HORIZON_S, projection_times, time_to_collision_at, ttc_within_bound

#: Fraction of the route length counted as "reached the end".
ROUTE_COMPLETE_FRACTION = 0.98
#: `comfort_source` of an episode row: what the comfort filters ran on.
COMFORT_FROM_REALISED, COMFORT_FROM_SPEED = "realised_acceleration", "speed_derivative"
#: Progress along the route: each point is searched within this arc length of the previous one
#: (a vehicle moves < 10 m per 0.1 s step) [m].
ROUTE_TRACK_SEARCH_M = 20.0


def _finite_or_none(x: float | None) -> float | None:
    if x is None:
        return None
    x = float(x)
    return x if np.isfinite(x) else None


# --- collisions --------------------------------------------------------------------------


def _boxes_at(log: EpisodeLog, step: int, index: np.ndarray | int) -> np.ndarray:
    st = log["state"][step, index]
    size = log["vehicle_size"][index]
    return box_corners(st[..., :2], st[..., 2], size[..., 0], size[..., 1])


def background_crashes(log: EpisodeLog, exclude: set[int]) -> tuple[int, int]:
    """(crashed vehicles, crash events) among vehicles not in `exclude`.

    An event is a step at which vehicles newly crash; n newly crashed vehicles at one
    step count as ceil(n / 2) events (collisions are pairwise).
    """
    crashed = log["crashed"].copy()
    for j in exclude:
        crashed[:, j] = False
    onset = crashed & ~np.vstack([np.zeros((1, crashed.shape[1]), bool), crashed[:-1]])
    per_step = onset.sum(axis=1)
    return int(crashed.any(axis=0).sum()), int(np.ceil(per_step / 2.0).sum())


# --- TTC and distance ---------------------------------------------------------------------


def time_to_collision(log: EpisodeLog, lateral_too: np.ndarray | None = None,
                      collisions: list[Collision] | None = None) -> np.ndarray:
    """TTC [S] of the ego at every step (inf where none within the horizon, NaN outside the policy phase).
    lateral_too [S] bool: the steps at which nuPlan counts lateral agents too (the ego not within one
    lane or connected lanes, or in a junction; None: never); `collisions`: the ego's (their other
    vehicles drop out from the collision on, an at-fault one's step has TTC 0)."""
    collisions = collisions or []
    collided_at = {c.other_index: c.step for c in collisions}
    at_fault_steps = {c.step for c in collisions if c.at_fault}
    ego = log.ego
    state = log["state"].astype(np.float64)
    present = log["present"]
    size = log["vehicle_size"].astype(np.float64)
    active = log["policy_active"] if log["policy_active"].any() else np.ones(log.num_steps, bool)
    times = projection_times()  # [H]
    ttc = np.full(log.num_steps, np.nan)
    for step in np.flatnonzero(active & present[:, ego]):
        if step in at_fault_steps:
            ttc[step] = 0.0
            continue
        others = np.array([j for j in np.flatnonzero(present[step])
                           if j != ego and collided_at.get(int(j), step + 1) > step], int)
        lateral = bool(lateral_too[step]) if lateral_too is not None else False
        ttc[step] = time_to_collision_at(state[step, ego], size[ego], state[step, others].reshape(-1, 4),
                                         size[others].reshape(-1, 2), times, lateral_too=lateral)
    return ttc


def min_distance(log: EpisodeLog) -> float | None:
    """Smallest box-to-box distance between the ego and any other vehicle over the policy phase [m]."""
    ego = log.ego
    present = log["present"]
    active = _after_takeover(log["policy_active"])
    best = np.inf
    for step in np.flatnonzero(active & present[:, ego]):
        others = np.flatnonzero(present[step])
        others = others[others != ego]
        if others.size == 0:
            continue
        d = box_distance(_boxes_at(log, step, np.full(len(others), ego)), _boxes_at(log, step, others))
        best = min(best, float(d.min()))
    return best if np.isfinite(best) else None


# --- route --------------------------------------------------------------------------------


def _project_along_route(xy: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Arc lengths [n] of a trajectory [n, 2] on a route [m, 2] that may pass near itself
    (roundabout): each point is projected within ROUTE_TRACK_SEARCH_M of the previous one."""
    arclength = polyline_arclength(line)
    out = np.empty(len(xy))
    prev = None
    for i, p in enumerate(xy):
        out[i] = project_on_polyline(p, line, arclength, prev, ROUTE_TRACK_SEARCH_M)[0][0]
        prev = out[i]
    return out


# --- comfort ------------------------------------------------------------------------------


def comfort_checks(speed: np.ndarray, heading: np.ndarray, dt: float, judged_from: int = 0,
                   realised: np.ndarray | None = None) -> dict[str, Any]:
    """Each check's pass flag and extreme value (sim/rules/comfort.py) over the states from `judged_from`
    on, the earlier ones being the filters' context; None values when the trajectory is too short.
    speed, heading [n]; `realised` [n, 2]: the longitudinal and lateral acceleration each state
    carries (None: derived from speed and heading)."""
    if len(speed) - judged_from < MIN_STATES:
        return {f"comfort_{c}_ok": None for c in COMFORT_CHECKS} | {"comfortable": None}
    if realised is None:
        sig = comfort_signals(np.asarray(speed, np.float64), np.asarray(heading, np.float64), dt)
    else:
        realised = np.asarray(realised, np.float64)
        sig = comfort_signals_from_acceleration(realised[:, 0], realised[:, 1], np.asarray(heading, np.float64), dt)
    extremes = comfort_extremes(sig, judged_from)
    passes = comfort_passes(extremes)
    out: dict[str, Any] = {}
    out["comfort_lon_accel_min"] = float(extremes["lon_accel_min"])
    out["comfort_lon_accel_max"] = float(extremes["lon_accel_max"])
    out["comfort_lon_accel_ok"] = bool(passes["lon_accel"])
    for name, _ in ABS_BOUNDS:
        out[f"comfort_{name}_max_abs"] = float(extremes[f"{name}_max_abs"])
        out[f"comfort_{name}_ok"] = bool(passes[name])
    out["comfortable"] = all(out[f"comfort_{c}_ok"] for c in COMFORT_CHECKS)
    # How far the worst check is beyond its bound, as a fraction of the bound (0 if all pass).
    excess = [max(0.0, MIN_LON_ACCEL - out["comfort_lon_accel_min"]) / abs(MIN_LON_ACCEL),
              max(0.0, out["comfort_lon_accel_max"] - MAX_LON_ACCEL) / MAX_LON_ACCEL]
    for name, bound in ABS_BOUNDS:
        excess.append(max(0.0, out[f"comfort_{name}_max_abs"] - bound) / bound)
    out["comfort_worst_excess"] = float(max(excess))
    return out


# --- prediction ---------------------------------------------------------------------------


def online_prediction_error(log: EpisodeLog) -> dict[str, Any]:
    """minADE/minFDE (same mode) and top-mode ADE/FDE of the logged predictions of non-ego vehicles."""
    pred_step, pred_vehicle = log["pred_step"], log["pred_vehicle"]
    out: dict[str, Any] = {"pred_count": 0, "pred_min_ade_m": None, "pred_min_fde_m": None,
                           "pred_top_ade_m": None, "pred_top_fde_m": None}
    if pred_step.size == 0:
        return out
    horizon = log["pred_delta_cm"].shape[2]
    s_max = log.num_steps
    keep = (pred_vehicle != log.ego) & (pred_step + horizon < s_max)
    rows = np.flatnonzero(keep)
    if rows.size == 0:
        return out
    future_idx = pred_step[rows, None] + np.arange(1, horizon + 1)[None]  # [r, T]
    veh = pred_vehicle[rows, None]
    observed = log["present"][future_idx, veh].all(axis=1)
    rows, future_idx, veh = rows[observed], future_idx[observed], veh[observed]
    if rows.size == 0:
        return out
    truth = log["state"][future_idx, veh, :2].astype(np.float64)  # [r, T, 2]
    traj = log.pred_traj()[rows]  # [r, K, T, 2]
    probs = log["pred_probs"][rows]  # [r, K]
    every_step = np.ones(truth.shape[:2], bool)  # [r, T]: only fully observed futures are kept above
    best = per_agent_metrics(traj, probs, truth, every_step)  # the minFDE mode and its ADE
    r = np.arange(len(rows))
    top_traj = traj[r, np.argmax(probs, axis=1)][:, None]  # [r, 1, T, 2]
    top = per_agent_metrics(top_traj, np.ones((len(rows), 1)), truth, every_step)  # the one mode's ADE/FDE
    out.update(
        pred_count=int(len(rows)),
        pred_min_ade_m=float(best["minADE"].mean()), pred_min_fde_m=float(best["minFDE"].mean()),
        pred_top_ade_m=float(top["minADE"].mean()), pred_top_fde_m=float(top["minFDE"].mean()),
    )
    return out


# --- timing and planner -------------------------------------------------------------------


def _timing_stats(values: np.ndarray, prefix: str) -> dict[str, float | None]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {f"{prefix}_mean_ms": None, f"{prefix}_median_ms": None, f"{prefix}_p95_ms": None}
    return {
        f"{prefix}_mean_ms": float(v.mean() * 1e3),
        f"{prefix}_median_ms": float(np.median(v) * 1e3),
        f"{prefix}_p95_ms": float(np.percentile(v, 95) * 1e3),
    }


def planner_statistics(log: EpisodeLog) -> dict[str, Any]:
    fb = log["plan_fallback"]
    planned = fb != NO_PLAN
    names = log.meta.get("fallback_names", [""])
    reasons: dict[str, int] = {}
    for code in fb[planned & (fb != SOLVER_PLAN)]:
        name = names[int(code)] if 0 <= int(code) < len(names) else f"code {int(code)}"
        reasons[name] = reasons.get(name, 0) + 1
    events = log.meta.get("events", [])
    return {
        "planned_steps": int(planned.sum()),
        "planner_fallbacks": int((planned & (fb != SOLVER_PLAN)).sum()),
        "planner_fallback_reasons": reasons,
        "solver_errors": sum(1 for e in events if e.get("kind") == "solver_error"),
    } | contingency_statistics(events)


def contingency_statistics(events: list[dict[str, Any]]) -> dict[str, Any]:
    """The contingency planner's steps (planner_based.CONTINGENCY_EVENT): the steps that drove a
    tree, the mean probability those trees' kept scenarios covered (None without one), and the
    steps whose tree failed its check and fell back to the robust planner, whose plan or own
    fallback was driven instead (0 for a robust planner)."""
    trees = [e for e in events if e.get("kind") == CONTINGENCY_EVENT]
    covered = [float(e["covered"]) for e in trees if e.get("tree")]
    return {
        "contingency_steps": len(covered),
        "contingency_covered_mean": float(np.mean(covered)) if covered else None,
        "contingency_robust_fallbacks": sum(1 for e in trees if not e.get("tree")),
    }


# --- everything ---------------------------------------------------------------------------


def _collision_metrics(collisions: list[Collision]) -> dict[str, Any]:
    """The ego's collisions after takeover: the first one's step, partner, type, fault, speed and
    energy, and every one's type."""
    col = collisions[0] if collisions else None
    return {
        "ego_collision": col is not None,
        "ego_collisions": len(collisions),
        "collision_step": None if col is None else col.step,
        "collision_with": None if col is None else col.other_id,
        "collision_type": None if col is None else col.type,
        "collision_at_fault": None if col is None else col.at_fault,
        "collision_types": [c.type for c in collisions],
        "collision_lines": [collision_line(c) for c in collisions],
        "stopped_in_junction_collisions": sum(1 for c in collisions if collision_line(c) != c.type),
        "at_fault_collision_types": [c.type for c in collisions if c.at_fault],
        "at_fault_collision": any(c.at_fault for c in collisions),
        "collision_speed_mps": None if col is None else col.ego_speed,
        "collision_delta_v_mps": None if col is None else col.ego_delta_v,
    }


def _road_metrics(log: EpisodeLog, occupancy: RoadOccupancy, off_drivable: np.ndarray, phase: np.ndarray,
                  ego_speed: np.ndarray) -> dict[str, Any]:
    """Drivable area, straddling, driving direction and speed limit over the policy phase [S] bool
    (ego_speed [n]: the ego's speed at its steps); None without lane geometry in the log."""
    dt = log.step_s
    if not (len(log["lane_width"]) > 0 and phase.any()):
        return dict(drivable_area_ok=None, straddling_s=None, driving_direction_score=None,
                    against_direction_max_m=None, speed_limit_compliance=None)
    out: dict[str, Any] = {"drivable_area_ok": bool(not off_drivable[phase].any()),
                           "straddling_s": float(occupancy.straddling[phase].sum() * dt)}
    against = np.where(phase, occupancy.against_direction_m, 0.0)
    out["driving_direction_score"], out["against_direction_max_m"] = driving_direction_score(against, dt)
    out["speed_limit_compliance"] = speed_limit_compliance(ego_speed, occupancy.speed_limit[phase], dt)
    return out


def _background_metrics(log: EpisodeLog, collisions: list[Collision]) -> dict[str, Any]:
    """The ego's warm-up collisions, other vehicles' crashes and the scene's speed clamps (never the policy's)."""
    ego = log.ego
    warmup = ~_after_takeover(log["policy_active"])
    # A vehicle the ego hit during warm-up is not background either.
    n_bg, n_events = background_crashes(log, {ego} | {c.other_index for c in collisions})
    return {
        "ego_collision_in_warmup": bool((log["crashed"][:, ego] & warmup).any()),
        "background_crashed_vehicles": n_bg,
        "background_crash_events": n_events,
        # Vehicles that would have reversed (speed clamped at 0, sim/scene/env.py SpeedClamp).
        "speed_clamps": log.meta.get("speed_clamps"),
        "speed_clamped_vehicles": log.meta.get("speed_clamped_vehicles"),
    }


def _ttc_metrics(log: EpisodeLog, occupancy: RoadOccupancy, collisions: list[Collision]) -> dict[str, Any]:
    """The smallest TTC over the policy phase (capped at the horizon), whether it passes, and the
    smallest box distance."""
    ttc = time_to_collision(log, occupancy.straddling | occupancy.in_junction, collisions)
    finite_ttc = ttc[~np.isnan(ttc)]
    out: dict[str, Any] = {"min_ttc_s": None, "ttc_ok": None}
    if finite_ttc.size:
        m = float(np.min(finite_ttc))
        out = {"min_ttc_s": min(m, TTC_HORIZON_S), "ttc_ok": ttc_within_bound(m)}
    out["min_distance_m"] = min_distance(log)
    return out


def _route_metrics(log: EpisodeLog, ego_state: np.ndarray, phase: np.ndarray) -> dict[str, Any]:
    """Progress along the route, its completion, the mean speed and highway-env's off-road flag
    of the ego's states ego_state [n, 4] over the policy phase [S] bool."""
    route = log["route_line"].astype(np.float64)
    out: dict[str, Any] = {"progress_m": None, "route_completion": None, "route_completed": None,
                           "reference_progress_m": None}
    if len(ego_state) and len(route) >= 2:
        s = _project_along_route(ego_state[:, :2], route)
        total = polyline_length(route)
        progress = float(s[-1] - s[0])
        remaining = total - float(s[0])
        out["progress_m"] = progress
        # The CLS progress reference: free flow along the route from the takeover state.
        out["reference_progress_m"] = episode_reference_progress(log, float(s[0]), float(ego_state[0, 3]),
                                                                 int(np.flatnonzero(phase)[0]))
        out["route_completion"] = float(np.clip(progress / remaining, 0.0, 1.0)) if remaining > 1e-6 else None
        out["route_completed"] = bool(
            log.meta.get("termination") == "route_end" or float(s[-1]) >= ROUTE_COMPLETE_FRACTION * total
        )
    out["mean_speed_mps"] = float(ego_state[:, 3].mean()) if len(ego_state) else None
    out["offroad"] = bool((~log["on_road"][phase, log.ego]).any()) if len(ego_state) else None
    return out


def _episode_comfort(log: EpisodeLog, phase: np.ndarray) -> dict[str, Any]:
    """The comfort checks of the ego over the policy phase [S] bool; the filters see up to
    FILTER_REACH warm-up states before the takeover, only the policy's are judged."""
    ego = log.ego
    if not phase.any():
        return {f"comfort_{c}_ok": None for c in COMFORT_CHECKS} | {"comfortable": None, "comfort_source": None}
    first = int(np.flatnonzero(phase)[0])
    start = first
    while start > 0 and first - start < FILTER_REACH and log["present"][start - 1, ego]:
        start -= 1
    steps = np.concatenate([np.arange(start, first), np.flatnonzero(phase)])
    trace = log["state"][steps, ego].astype(np.float64)
    realised = _realised_accelerations(log, steps)
    out = comfort_checks(trace[:, 3], trace[:, 2], log.step_s, judged_from=first - start, realised=realised)
    out["comfort_source"] = COMFORT_FROM_SPEED if realised is None else COMFORT_FROM_REALISED
    return out


def _realised_accelerations(log: EpisodeLog, steps: np.ndarray) -> np.ndarray | None:
    """[n, 2] the longitudinal and lateral acceleration the ego's states at `steps` [n] carry: those
    realised over the step into each (the lateral one the step's yaw rate x the speed it started
    from); None where the log lacks any of them."""
    rows = steps - 1
    if rows.size == 0 or rows.min() < 0:
        return None
    motion = log["ego_realised"][rows].astype(np.float64)  # [n, 2] acceleration, yaw rate
    if not np.isfinite(motion).all():
        return None
    speed_before = log["state"][rows, log.ego, 3].astype(np.float64)
    return np.stack([motion[:, 0], speed_before * motion[:, 1]], axis=-1)


def episode_metrics(log: EpisodeLog) -> dict[str, Any]:
    """All per-episode metrics of the module docstring, JSON-able; None where not computable."""
    ego = log.ego
    active = log["policy_active"]
    phase = _after_takeover(active) & log["present"][:, ego]
    ego_state = log["state"][phase, ego].astype(np.float64)  # [n, 4]
    out: dict[str, Any] = {
        "steps": int(log.num_steps),
        "policy_steps": int(active.sum()),
        "duration_s": float((log.num_steps - 1) * log.step_s),
        "termination": log.meta.get("termination"),
    }
    occupancy = road_occupancy(log.lanes, log["lane_width"], log["lane_speed_limit"],
                               np.where(log["present"][:, ego, None], log["state"][:, ego], np.nan),
                               float(log["vehicle_size"][ego, 0]), float(log["vehicle_size"][ego, 1]))
    off_drivable = occupancy.off_drivable | (log["present"][:, ego] & ~log["on_road"][:, ego])
    collisions = ego_collisions(log, occupancy.straddling, off_drivable, occupancy.in_junction)
    out.update(_collision_metrics(collisions))
    out.update(_road_metrics(log, occupancy, off_drivable, phase, ego_state[:, 3]))
    out.update(_background_metrics(log, collisions))
    out.update(_ttc_metrics(log, occupancy, collisions))
    out.update(_route_metrics(log, ego_state, phase))
    out.update(_episode_comfort(log, phase))
    out.update(online_prediction_error(log))
    out.update(planner_statistics(log))
    for part in ("sim", "extract", "predict", "plan", "step"):
        out.update(_timing_stats(log[f"time_{part}"][active], f"time_{part}"))
    return {k: (_finite_or_none(v) if isinstance(v, float) else v) for k, v in out.items()}
