"""The planner's decisions about its neighbours: yield or pass per start, and whether a plan is safe.

Yield decisions: each start decides its conflicts yield-or-pass from its own path
(conflicts.decide), never asking for harder braking than the plan can do from the applied
control at nuPlan's jerk bound; where it yields, the progress term's reference speed is capped
by the car-following speed behind the yielded conflicts. The starts are then ordered cheapest
first on their own problems.

Safety: a solution is accepted if finite, no worse than its start and not reversing, and is
kept if its boxes clear every probable neighbour mode (safety_check.py), a car closing from
behind aside. Where every plan overlaps, plans are compared by their predicted impact speed.
"""
from __future__ import annotations

import numpy as np

from .config import PlannerConfig
from .conflicts import CorridorOccupancy, decide
from .dynamics import CONTROL_DIM, rollout
from .initial_plan import stopping_accelerations
from .problem import ProblemInstance, pack_params
from .reference import LaneReference, lane_reference
from .residuals import NO_YIELD_LIMIT
from .safety_check import CheckResult, check_plan, closes_from_behind, path_velocities
from .solver import SolveResult
from .starts import Start, car_following_controls

#: A solution may exceed its start's cost by this relative amount (round-off) and still count as no worse.
COST_ACCEPT_SLACK = 1e-9
#: [m/s] a plan's speed may fall this far below its floor (round-off) and still not count as reversing.
SPEED_FLOOR_SLACK = 1e-9


def braking_envelope(inst: ProblemInstance, previous: np.ndarray | None, config: PlannerConfig
                     ) -> tuple[np.ndarray, np.ndarray]:
    """(arc length [T], speed [T]) of the hardest braking a plan can do, from the applied control
    at nuPlan's jerk bound: no yield asks for more (conflicts.decide), so yielding never fights
    the jerk_limit term."""
    cfg = config
    state0, T = inst.state0, cfg.horizon_steps
    braking = stopping_accelerations(state0[3], T, cfg.step_s, cfg.acceleration_range[0], cfg.acceleration_range[1],
                                     start=None if previous is None else float(previous[0]), max_jerk=cfg.max_jerk)
    braking_speed = state0[3] + cfg.step_s * np.cumsum(braking)
    braking_s = inst.ego_arclength + cfg.step_s * np.cumsum(
        np.maximum(np.concatenate([[state0[3]], braking_speed[:-1]]), 0.0))
    return braking_s, braking_speed


def start_problem(inst: ProblemInstance, occupancy: CorridorOccupancy, controls: np.ndarray,
                  braking: tuple[np.ndarray, np.ndarray], config: PlannerConfig
                  ) -> tuple[np.ndarray, LaneReference, tuple, np.ndarray]:
    """(params [P], lane reference, yield decisions, speed cap [T]) of the problem started from
    controls [T, 2]: its conflicts of `occupancy` decided yield-or-pass from its own path, the
    progress term's reference speed capped behind the yielded ones; `braking` is braking_envelope's."""
    cfg = config
    T, state0 = cfg.horizon_steps, inst.state0
    path = rollout(state0, controls, cfg.step_s, cfg.wheelbase)
    ref = lane_reference(inst.centre, path[:, :2])
    limit, decisions = decide(occupancy, ref.arclength, inst.ego_arclength, inst.ego_size[0], cfg.step_s,
                              cfg.conflicts, *braking)
    cap = np.full(T, np.inf)
    if np.any(limit < NO_YIELD_LIMIT):
        follow = car_following_controls(inst, limit, cfg, speeds_only=True)
        cap = np.maximum(state0[3] + cfg.step_s * np.cumsum(follow), 0.0)
    return pack_params(inst, ref, limit, cap, cfg), ref, tuple(decisions), cap


def decided_starts(inst: ProblemInstance, start_controls: dict, previous: np.ndarray | None,
                   config: PlannerConfig) -> dict[str, Start]:
    """name -> Start for every start of PlannerConfig.starts that has controls [T, 2], each with
    its own yield decisions and problem, cheapest first (stable: config order on ties)."""
    cfg = config
    braking = braking_envelope(inst, previous, cfg)
    starts = []
    for name in cfg.starts:
        controls = start_controls.get(name)
        if controls is None:
            continue
        params, ref, decisions, cap = start_problem(inst, inst.occupancy, controls, braking, cfg)
        cost = inst.cost(controls.reshape(-1), params)
        starts.append((name, Start(controls, params, ref, decisions, cost, cap)))
    starts.sort(key=lambda item: item[1].cost if np.isfinite(item[1].cost) else np.inf)
    return dict(starts)


def speed_floor(state0: np.ndarray, config: PlannerConfig) -> np.ndarray:
    """[T] the lowest speed a plan may reach at each step: min_plan_speed, or lower where a
    negative start speed cannot be brought back faster at the largest acceleration."""
    cfg = config
    recover = state0[3] + cfg.acceleration_range[1] * cfg.step_s * np.arange(1, cfg.horizon_steps + 1)
    return np.minimum(cfg.min_plan_speed, recover) - SPEED_FLOOR_SLACK


def accept(result: SolveResult, start_cost: float, state0: np.ndarray, config: PlannerConfig) -> tuple[bool, str]:
    """Accept a solution if finite, no worse than its start and not reversing (converged or not)."""
    cfg = config
    if not np.all(np.isfinite(result.controls)) or not np.isfinite(result.cost):
        return False, f"solver returned a non-finite solution (status {result.status})"
    if np.isfinite(start_cost) and result.cost > start_cost * (1 + COST_ACCEPT_SLACK) + COST_ACCEPT_SLACK:
        return False, f"solution cost {result.cost:.6g} is worse than its start's {start_cost:.6g}"
    states = rollout(state0, result.controls.reshape(-1, CONTROL_DIM), cfg.step_s, cfg.wheelbase)
    if not np.all(np.isfinite(states)):
        return False, "solution rollout is not finite"
    if np.any(states[:, 3] < speed_floor(state0, cfg)):
        return False, f"solution reverses (min speed {states[:, 3].min():.3f} m/s < {cfg.min_plan_speed})"
    return True, ""


def safety_check(inst: ProblemInstance, controls: np.ndarray, config: PlannerConfig) -> CheckResult:
    """The box-overlap check of controls [T, 2] against every probable mode (ConflictSettings),
    ignoring a car closing from behind (`check_states`)."""
    states = rollout(inst.state0, controls, config.step_s, config.wheelbase)
    occ = inst.occupancy
    return check_states(inst, states, occ, ~occ.closing_from_behind, config)


def check_states(inst: ProblemInstance, states: np.ndarray, occupancy: CorridorOccupancy, use: np.ndarray,
                 config: PlannerConfig) -> CheckResult:
    """The box-overlap check of plan states [T', 4] (the first T' steps of a plan) against the
    modes of `occupancy` selected by `use` [C], ignoring a car closing from behind: in the ego's
    corridor from the start (CorridorOccupancy.closing_from_behind, where `use` leaves it out), or,
    off the route's line (a car following the ego round a ring, or cutting into its side from
    behind), one in contact only from behind the ego's rear and faster, at every overlapping step
    (safety_check.closes_from_behind). Braking for such a car only makes the contact worse; the
    safety residual still pushes the plan away from it."""
    cfg = config
    steps = len(states)
    j, k = occupancy.neighbour[use], occupancy.mode[use]
    d = inst.directions[j, k, :steps]  # [C, T', 2]
    headings = np.arctan2(d[..., 1], d[..., 0])
    traj, sizes = inst.neighbours.traj[j, k, :steps], inst.neighbours.size[j]
    result = check_plan(states, inst.ego_size, traj, headings, sizes, j, k)
    if result.passed:
        return result
    rear = set()
    for (jj, kk), overlap in zip(result.overlapping, result.overlap_steps):
        path = inst.neighbours.traj[jj, kk]  # [T, 2]
        velocity = path_velocities(path, cfg.step_s)
        # From behind at every overlapping step: a car that would go on alongside to the ego's
        # front (into a creeping ego's nose) stays in the check.
        if all(closes_from_behind(states[t], inst.ego_size[0], path[t], velocity[t]) for t in overlap):
            rear.add((jj, kk))
    if not rear:
        return result
    keep = np.array([(a, b) not in rear for a, b in zip(j, k)], bool)
    return check_plan(states, inst.ego_size, traj[keep], headings[keep], sizes[keep], j[keep], k[keep])


def impact_speed(inst: ProblemInstance, controls: np.ndarray, check: CheckResult, config: PlannerConfig) -> float:
    """The predicted impact speed [m/s] of controls [T, 2]: the largest closing speed |v_ego - v_other|
    (velocity vectors) over the modes overlapping at the first overlapping step (0 if none).

    The relative, not the ego's own, speed: braking lowers the ego's speed but raises the impact
    of a car running into it from behind or from the side behind its front (nuPlan's collision
    energy is the same delta-v)."""
    if check.passed:
        return 0.0
    cfg = config
    t = check.first_overlap_step
    state = rollout(inst.state0, controls, cfg.step_s, cfg.wheelbase)[t]
    ego_velocity = state[3] * np.array([np.cos(state[2]), np.sin(state[2])])
    closing = 0.0
    for j, k in check.first_overlapping:
        other_velocity = path_velocities(inst.neighbours.traj[j, k], cfg.step_s)[t]
        closing = max(closing, float(np.linalg.norm(ego_velocity - other_velocity)))
    return closing
