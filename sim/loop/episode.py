"""One closed-loop episode: scenario + policy + seed -> an EpisodeLog.

reset -> at least 2 s of history with the ego on highway-env's IDM along its route -> at takeover
(the first step from TAKEOVER_STEP on at which the warm-up ego is settled in its lane, TakeoverRule) the
policy (sim/loop/policy.py, built by sim.loop.policies.registry.build_policy) is reset on the episode's
context -> then every 0.1 s: `policy.act(observation)` -> its `Decision.control` applied through
highway-env's continuous action (or `env.step(None)` when the control is None: highway-env's
IDM drives the ego) -> step, the decision's prediction, plan, timings and events logged, and at
every step (warm-up included) the acceleration and yaw rate the ego realised (`realised_motion`).
Stops at the scenario's duration, an ego collision, the ego off the road, or the route's end.
The loop knows no policy kind; what a policy does on a failure (e.g. the planner policies'
exception fallback, sim/loop/policies/planner_based.py) is the policy's.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from motion.angles import wrap_angle
from predictor.sample import FUTURE_STEPS, HISTORY_STEPS
from scenarios import Scenario
from sim.loop.episode_log import EpisodeLog, EpisodeRecorder
from sim.loop.policy import Decision, Observation, Policy, context_from_env
from sim.scene.route import EgoRoute

#: The planner's first step acts on the state after HISTORY_STEPS states (2 s at 10 Hz).
TAKEOVER_STEP = HISTORY_STEPS - 1
#: The route has ended when this little of it is left ahead of the ego [m].
ROUTE_END_MARGIN_M = 5.0
#: Logged lanes and route: only what the ego can reach (highway-env's top speed 40 m/s) [m].
MAX_SPEED_MPS = 40.0
LOG_MARGIN_M = 60.0
#: Lane geometry in the log is sampled every LOG_LANE_SPACING_M [m].
LOG_LANE_SPACING_M = 2.0


@dataclass(frozen=True)
class TakeoverRule:
    """When the policy takes over from highway-env's IDM ego.

    At the first step from TAKEOVER_STEP on at which the ego is settled in its lane: within
    max_lateral_offset_m of the lane's centre line and moving towards or away from it at no more
    than max_lateral_speed_mps (speed x sin of the heading error to the lane; the lane-following
    controller's lag on a curve stays below it). At the latest max_delay_steps later. Without it,
    most highway episodes (10 of 16 seeds measured from 100000) were taken over in the middle of a
    MOBIL lane change, whose lateral acceleration (up to 11.6 m/s^2) was then charged to the
    policy's comfort.
    """

    max_lateral_offset_m: float = 0.5
    max_lateral_speed_mps: float = 0.5
    #: At most this many steps after TAKEOVER_STEP (4 s); 0 takes over at TAKEOVER_STEP always.
    max_delay_steps: int = 40

    def settled(self, env) -> bool:
        changing, offset, heading_error = env.ego_lane_deviation()
        lateral_speed = float(env.ego_state().speed) * np.sin(heading_error)
        return (not changing and abs(offset) <= self.max_lateral_offset_m
                and abs(lateral_speed) <= self.max_lateral_speed_mps)

    def takes_over(self, env, step: int) -> bool:
        """Whether the policy takes over at `step` (called once per warm-up step from TAKEOVER_STEP on)."""
        return step >= TAKEOVER_STEP and (step - TAKEOVER_STEP >= self.max_delay_steps or self.settled(env))


@dataclass(frozen=True)
class EpisodeConfig:
    #: Stop at the scenario's duration; a shorter max_steps cuts episodes (tests, benchmarks).
    max_steps: int | None = None
    takeover: TakeoverRule = TakeoverRule()
    #: Background traffic: highway-env's behaviour models ("default") or reactive traffic
    #: ("reactive", sim/scene/reactive_traffic.py); the log's meta["traffic"] says which ran.
    traffic: str = "default"
    #: highway-env's hot queries through the scene's exact cheaper versions (SceneEnv
    #: pruned_queries); False runs highway-env's own, the same episode slower (benchmarks).
    pruned_queries: bool = True


def _log_geometry(env, route: EgoRoute, s0: float,
                  duration_s: float) -> tuple[list[np.ndarray], list[float], list[float], np.ndarray]:
    """(lane polylines, widths, speed limits, route line) cropped to what the ego can reach in the episode."""
    reach = MAX_SPEED_MPS * duration_s + LOG_MARGIN_M
    r = route.route
    keep = (r.arclength >= s0 - LOG_MARGIN_M) & (r.arclength <= s0 + reach)
    route_pts = r.points[keep] if keep.sum() >= 2 else r.points
    lo, hi = route_pts.min(0) - LOG_MARGIN_M, route_pts.max(0) + LOG_MARGIN_M
    lanes, widths, limits = [], [], []
    for pts, width, limit in env.lane_polylines(LOG_LANE_SPACING_M):
        inside = np.all((pts >= lo) & (pts <= hi), axis=1)
        if inside.sum() < 2:
            continue
        # Split into contiguous runs of kept points.
        idx = np.flatnonzero(inside)
        for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
            if len(run) >= 2:
                lanes.append(pts[run].astype(np.float32))
                widths.append(width)
                limits.append(limit)
    return lanes, widths, limits, route_pts


def realised_motion(before, after, dt: float) -> tuple[float, float]:
    """(acceleration [m/s^2], yaw rate [rad/s]) the ego realised over one step of `dt` from the
    VehicleState `before` to `after`: highway-env's bicycle integrates speed and heading once per
    step (simulation and policy both at 10 Hz), so the difference quotients are what it applied
    after its clamps (top speed, a crashed vehicle braking to rest) and after our scenes' speed
    clamp at 0."""
    return (float(after.speed - before.speed) / dt, float(wrap_angle(after.heading - before.heading)) / dt)


def _episode_meta(scenario: Scenario, policy: Policy, seed: int, config: EpisodeConfig,
                  route: EgoRoute, extra: dict[str, Any] | None) -> dict[str, Any]:
    """What the episode ran with (its log's meta): the policy's metadata, plus the caller's `extra`."""
    meta = {"scenario": scenario.name, "policy": policy.name, "seed": int(seed), "level": scenario.level.label}
    meta.update(policy.metadata())
    meta.update({
        "env_config": scenario.env_config(), "episode_config": asdict(config), "traffic": config.traffic,
        "route_lanes": [list(map(str, lane)) for lane in route.route.lanes],
    })
    meta.update(extra or {})
    return meta


def _take_over(env, policy: Policy, route: EgoRoute) -> None:
    """The takeover: a policy that drives the ego gets the continuous kinematic ego; the policy is reset."""
    if policy.drives_ego:
        env.make_ego_controlled()
    policy.reset(context_from_env(env, route))


def _record_decision(recorder: EpisodeRecorder, step: int, decision: Decision, control: np.ndarray) -> None:
    """The decision's events and fields in the log; `control` is what the ego applied."""
    for kind, info in decision.events:
        recorder.add_event(step, kind, **info)
    ids = traj = probs = None
    if decision.prediction is not None:
        predicted = np.asarray(decision.prediction.predicted, bool)
        ids = np.asarray(decision.prediction_ids)[predicted]
        traj = np.asarray(decision.prediction.traj)[predicted]
        probs = np.asarray(decision.prediction.probs)[predicted]
    recorder.record_decision(
        step, control=control, pred_vehicle_ids=ids, pred_traj=traj, pred_probs=probs,
        plan_states=decision.plan_states, plan_cost=decision.plan_cost, plan_fallback=decision.fallback,
        plan_iterations=decision.plan_iterations, plan_reference=decision.plan_reference,
        timings=decision.timings,
    )


def _termination(env, route: EgoRoute, recorder: EpisodeRecorder, step: int) -> str | None:
    """Why the episode ends after `step` (logged as an event), or None while it goes on."""
    ego = env.ego_state()
    if ego.crashed:
        reason = "ego_collision"
    elif not ego.on_road:
        reason = "offroad"
    elif route.remaining(np.array([ego.x, ego.y])) < ROUTE_END_MARGIN_M:
        reason = "route_end"
    else:
        return None
    recorder.add_event(step + 1, reason)
    return reason


def run_episode(
    scenario: Scenario,
    policy: Policy,
    seed: int,
    config: EpisodeConfig = EpisodeConfig(),
    meta: dict[str, Any] | None = None,
) -> EpisodeLog:
    """Simulate one episode of `policy` (reset here at takeover) and return its log (sim/loop/episode_log.py)."""
    from sim.scene.env import SceneEnv

    env = SceneEnv(scenario, seed, traffic=config.traffic, pruned_queries=config.pruned_queries)
    env.reset()
    env.make_ego_idm()
    route = env.ego_route()
    ego = env.ego_state()
    s_start = route.progress(np.array([ego.x, ego.y]))
    lanes, widths, limits, route_pts = _log_geometry(env, route, s_start, scenario.duration_s)
    recorder = EpisodeRecorder(_episode_meta(scenario, policy, seed, config, route, meta), ego_id=env.ego_id,
                               lanes=lanes, lane_widths=widths, route_line=route_pts, plan_steps=FUTURE_STEPS,
                               step_s=env.dt, lane_speed_limits=limits)
    last_step = scenario.steps if config.max_steps is None else min(scenario.steps, config.max_steps)
    termination = "duration"
    recorder.record_state(0, env.vehicle_states(), policy_active=False)
    bounds = env.control_bounds()
    applied: np.ndarray | None = None  # [2] physical control the ego applied last step
    takeover_step: int | None = None
    for step in range(last_step):
        active = takeover_step is not None
        if step == takeover_step:
            _take_over(env, policy, route)
        t_step = time.perf_counter()
        decision = policy.act(Observation(env=env, step=step, previous_control=applied)) if active else None
        action = None
        if decision is not None and decision.control is not None:
            action = bounds.to_normalised(float(decision.control[0]), float(decision.control[1]))
        ego_before = env.ego_state()
        t_sim = time.perf_counter()
        env.step(action)
        recorder.record_sim_time(step, time.perf_counter() - t_sim)
        recorder.record_realised_motion(step, *realised_motion(ego_before, env.ego_state(), env.dt))
        # What the ego applied this step, the policy's control or highway-env's IDM one during the
        # warm-up: at takeover the policy's first jerk and steering-rate terms start from the latter.
        applied = np.array(bounds.to_physical(action)) if action is not None else env.ego_applied_control()
        if decision is not None:
            _record_decision(recorder, step, decision, applied)
        # The state after the last warm-up step is the policy's first (its takeover state).
        if takeover_step is None and config.takeover.takes_over(env, step + 1):
            takeover_step = step + 1
        recorder.record_state(step + 1, env.vehicle_states(), policy_active=takeover_step is not None)
        if not active:
            continue
        recorder.record_step_time(step, time.perf_counter() - t_step)
        reason = _termination(env, route, recorder, step)
        if reason is not None:
            termination = reason
            break
    recorder.meta.update(speed_clamps=env.speed_clamp_events, speed_clamped_vehicles=env.speed_clamped_vehicles,
                         takeover_step=takeover_step)
    env.close()
    return recorder.finish(termination)
