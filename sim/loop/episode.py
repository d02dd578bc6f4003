"""One closed-loop episode: scenario + policy + seed -> an EpisodeLog (DESIGN.md section 6).

reset -> 2 s of history with the ego on highway-env's IDM along its route -> then every
0.1 s: extract the scene -> predict every agent in range -> plan on the route's reference
line(s) -> apply the plan's first control through highway-env's continuous action -> step.
Stops at the scenario's duration, an ego collision, the ego off the road, or the route's end.

A planner exception mid-episode does not end the episode: the previous plan shifted by one
step is applied (braking in lane if there is none), a "solver_error" event is logged and
the step counts as a fallback. The planner's own fallbacks (non-converged or rejected
solutions, planner/planner.py) are logged per step with their names.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from predictor.sample import FUTURE_STEPS, HISTORY_STEPS
from scenarios import Scenario
from sim.loop.episode_log import EpisodeLog, EpisodeRecorder
from sim.loop.policies import PolicySpec, build_predictor, checkpoint_checksum
from sim.scene.route import EgoRoute, RouteLine

#: The planner's first step acts on the state after HISTORY_STEPS states (2 s at 10 Hz).
TAKEOVER_STEP = HISTORY_STEPS - 1
#: The route has ended when this little of it is left ahead of the ego [m].
ROUTE_END_MARGIN_M = 5.0
#: Logged lanes and route: only what the ego can reach (highway-env's top speed 40 m/s) [m].
MAX_SPEED_MPS = 40.0
LOG_MARGIN_M = 60.0
#: Lane geometry in the log is sampled every LOG_LANE_SPACING_M [m].
LOG_LANE_SPACING_M = 2.0
#: Braking used when a planner exception leaves no previous plan [m/s^2].
EMERGENCY_DECELERATION = -4.0
#: Name of the fallback an exception in Planner.plan triggers.
FALLBACK_EXCEPTION = "exception_previous_shifted"


@dataclass(frozen=True)
class LaneChoice:
    """When the planner also tries the adjacent lanes' centre lines (multi-lane roads).

    Alternatives are planned when the plan on the current line falls back or ends slower
    than `slow_fraction` of the line's speed limit; an alternative replaces the current line
    only if its total cost is lower by more than `hysteresis` (relative), so the ego does
    not dither between lanes.
    """

    enabled: bool = True
    slow_fraction: float = 0.9
    hysteresis: float = 0.2


@dataclass(frozen=True)
class EpisodeConfig:
    lane_choice: LaneChoice = field(default_factory=LaneChoice)
    #: Stop at the scenario's duration; a shorter max_steps cuts episodes (tests, benchmarks).
    max_steps: int | None = None


@dataclass
class PolicyRuntime:
    """The heavy objects of one policy in one process, built once and reused across episodes."""

    spec: PolicySpec
    predictor: Any = None
    planner: Any = None
    planner_config: Any = None

    @classmethod
    def build(cls, spec: PolicySpec, planner_config: Any = None) -> "PolicyRuntime":
        predictor = build_predictor(spec)
        planner = None
        if spec.uses_planner:
            from planner import Planner

            from sim.loop.policies import planner_config as closed_loop_config

            planner_config = planner_config or closed_loop_config()
            planner = Planner(planner_config)
        return cls(spec=spec, predictor=predictor, planner=planner, planner_config=planner_config)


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


def _planning_input(scene: dict, prediction, line_pts: np.ndarray, speed: np.ndarray, ego_state: np.ndarray,
                    ego_size: tuple[float, float], previous_control: np.ndarray | None):
    from planner import PlanningInput

    ego_row = int(scene["ego"])
    predicted = np.asarray(prediction.predicted, bool)
    others = np.flatnonzero(predicted & (np.arange(len(predicted)) != ego_row))
    heading_now = np.asarray(scene["agent_heading"])[:, -1]
    initial = prediction.top_mode(ego_row)[:FUTURE_STEPS] if predicted[ego_row] else None
    return PlanningInput(
        ego_state=ego_state, ego_size=ego_size, reference_line=line_pts, speed_limit=speed,
        neighbour_traj=np.asarray(prediction.traj[others], np.float64),
        neighbour_probs=np.asarray(prediction.probs[others], np.float64),
        neighbour_size=np.asarray(scene["agent_size"], np.float64)[others],
        initial_traj=None if initial is None else np.asarray(initial, np.float64),
        previous_control=previous_control,
        neighbour_heading=heading_now[others].astype(np.float64),
    )


def _line_key(line: RouteLine) -> str:
    return "|".join(map(str, line.lanes[0]))


class _LinePlanner:
    """Plans on the current reference line and, when useful, its adjacent lanes' lines."""

    def __init__(self, planner, route: EgoRoute, choice: LaneChoice) -> None:
        self.planner, self.route, self.choice = planner, route, choice
        self.committed: RouteLine | None = None
        self._s: dict[str, float] = {}

    def _window(self, line: RouteLine, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = _line_key(line)
        s, _ = line.project(xy, self._s.get(key))
        self._s[key] = s
        return line.window(s)

    def plan(self, make_input, ego_xy: np.ndarray, lane_index) -> tuple[Any, int]:
        """(plan, index of its line among the candidates: 0 = the line kept last step)."""
        candidates = self.route.reference_lines(lane_index)
        if self.committed is not None and all(c is not self.committed for c in candidates):
            # Mid lane change towards a line that is no longer adjacent: abandon it.
            self.committed = None
        primary = self.committed if self.committed is not None else candidates[0]
        pts, speed = self._window(primary, ego_xy)
        best = self.planner.plan(make_input(pts, speed), warm_start_key=_line_key(primary))
        best_i, best_line = 0, primary
        limit = float(np.min(speed))
        slow = best.states[-1, 3] < self.choice.slow_fraction * limit
        if self.choice.enabled and len(candidates) > 1 and (best.fallback is not None or slow):
            others = [c for c in candidates if c is not primary]
            for i, line in enumerate(others, start=1):
                pts, speed = self._window(line, ego_xy)
                plan = self.planner.plan(make_input(pts, speed), warm_start_key=_line_key(line))
                better = plan.total_cost < best.total_cost * (1.0 - self.choice.hysteresis)
                if plan.fallback is None and (best.fallback is not None or better):
                    best, best_i, best_line = plan, i, line
        self.committed = best_line
        return best, best_i


def _episode_meta(scenario: Scenario, runtime: PolicyRuntime, seed: int, config: EpisodeConfig,
                  route: EgoRoute, extra: dict[str, Any] | None) -> dict[str, Any]:
    """What the episode ran with (its log's meta), plus the caller's `extra`."""
    spec = runtime.spec
    meta = {
        "scenario": scenario.name, "policy": spec.name, "seed": int(seed), "level": scenario.level.label,
        "policy_description": spec.description, "predictor": getattr(runtime.predictor, "name", None),
        "checkpoint_sha256": checkpoint_checksum(runtime.predictor),
        "env_config": scenario.env_config(), "takeover_step": TAKEOVER_STEP,
        "episode_config": asdict(config),
        "planner_config": asdict(runtime.planner_config) if runtime.planner_config is not None else None,
        "route_lanes": [list(map(str, lane)) for lane in route.route.lanes],
    }
    meta.update(extra or {})
    return meta


class _PlannerDriver:
    """The planner policies' decision at each step: extract the scene, predict, plan on the
    route's reference line(s), and convert the plan's first control into highway-env's action.

    A planner exception keeps the episode going: the previous plan shifted by one step (or
    braking in lane if there is none) is applied and a "solver_error" event is logged.
    """

    def __init__(self, runtime: PolicyRuntime, route: EgoRoute, choice: LaneChoice) -> None:
        runtime.planner.reset()
        self.predictor = runtime.predictor
        self.lines = _LinePlanner(runtime.planner, route, choice)
        self.bounds = None
        self.previous_plan: np.ndarray | None = None  # [T, 2] controls of the last applied plan

    def take_over(self, env) -> None:
        """The ego leaves highway-env's IDM for the continuous kinematic model the planner drives."""
        env.make_ego_controlled()
        self.bounds = env.control_bounds()

    def _plan(self, recorder: EpisodeRecorder, step: int, make_input, ego_xy: np.ndarray, lane_index):
        """(controls [T, 2], states or None, fallback name, cost, iterations, reference line index)."""
        try:
            plan, ref_index = self.lines.plan(make_input, ego_xy, lane_index)
            return plan.controls, plan.states, (plan.fallback or ""), plan.total_cost, plan.iterations, ref_index
        except Exception as exc:  # noqa: BLE001 - any planner failure: keep driving on the fallback
            recorder.add_event(step, "solver_error", error=f"{type(exc).__name__}: {exc}")
            if self.previous_plan is not None:
                controls = np.vstack([self.previous_plan[1:], self.previous_plan[-1:]])
            else:
                controls = np.tile([EMERGENCY_DECELERATION, 0.0], (FUTURE_STEPS, 1))
            return controls, None, FALLBACK_EXCEPTION, float("nan"), -1, -1

    def decide(self, env, recorder: EpisodeRecorder, step: int) -> np.ndarray:
        """The normalised action of this step; the decision (prediction, plan, timings) is recorded."""
        from sim.data.extract import scene_from_env

        t0 = time.perf_counter()
        scene = scene_from_env(env)
        t1 = time.perf_counter()
        prediction = self.predictor.predict(scene)
        t2 = time.perf_counter()
        ego = env.ego_state()
        ego_state = np.array([ego.x, ego.y, ego.heading, ego.speed], np.float64)
        ego_size = (ego.length, ego.width)
        prev_u = None if self.previous_plan is None else self.previous_plan[0]

        def make_input(pts: np.ndarray, speed: np.ndarray):
            return _planning_input(scene, prediction, pts, speed, ego_state, ego_size, prev_u)

        controls, states, fallback, cost, iters, ref_index = self._plan(
            recorder, step, make_input, ego_state[:2], env.ego_lane_index)
        t3 = time.perf_counter()
        self.previous_plan = np.asarray(controls, np.float64)
        control = self.previous_plan[0]
        action = self.bounds.to_normalised(float(control[0]), float(control[1]))
        predicted = np.asarray(prediction.predicted, bool)
        recorder.record_decision(
            step, control=np.array(self.bounds.to_physical(action)),
            pred_vehicle_ids=np.asarray(scene["agent_id"])[predicted],
            pred_traj=np.asarray(prediction.traj)[predicted], pred_probs=np.asarray(prediction.probs)[predicted],
            plan_states=states, plan_cost=cost, plan_fallback=fallback, plan_iterations=iters,
            plan_reference=ref_index, timings={"extract": t1 - t0, "predict": t2 - t1, "plan": t3 - t2},
        )
        return action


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
    runtime: PolicyRuntime,
    seed: int,
    config: EpisodeConfig = EpisodeConfig(),
    meta: dict[str, Any] | None = None,
) -> EpisodeLog:
    """Simulate one episode and return its log (sim/loop/episode_log.py)."""
    from sim.scene.env import SceneEnv

    spec = runtime.spec
    env = SceneEnv(scenario, seed)
    env.reset()
    env.make_ego_idm()
    route = env.ego_route()
    ego = env.ego_state()
    s_start = route.progress(np.array([ego.x, ego.y]))
    lanes, widths, limits, route_pts = _log_geometry(env, route, s_start, scenario.duration_s)
    recorder = EpisodeRecorder(_episode_meta(scenario, runtime, seed, config, route, meta), ego_id=env.ego_id,
                               lanes=lanes, lane_widths=widths, route_line=route_pts, plan_steps=FUTURE_STEPS,
                               step_s=env.dt, lane_speed_limits=limits)
    last_step = scenario.steps if config.max_steps is None else min(scenario.steps, config.max_steps)
    termination = "duration"
    recorder.record_state(0, env.vehicle_states(), policy_active=False)
    driver = _PlannerDriver(runtime, route, config.lane_choice) if runtime.planner is not None else None
    for step in range(last_step):
        active = step >= TAKEOVER_STEP
        planned = active and spec.uses_planner
        if planned and env.ego_is_idm:
            driver.take_over(env)
        t_step = time.perf_counter()
        action = driver.decide(env, recorder, step) if planned else None
        t_sim = time.perf_counter()
        env.step(action)
        recorder.record_sim_time(step, time.perf_counter() - t_sim)
        if active and not spec.uses_planner:
            recorder.record_decision(step, control=env.ego_applied_control())
        recorder.record_state(step + 1, env.vehicle_states(), policy_active=step + 1 >= TAKEOVER_STEP)
        if not active:
            continue
        recorder.record_step_time(step, time.perf_counter() - t_step)
        reason = _termination(env, route, recorder, step)
        if reason is not None:
            termination = reason
            break
    recorder.meta.update(speed_clamps=env.speed_clamp_events, speed_clamped_vehicles=env.speed_clamped_vehicles)
    env.close()
    return recorder.finish(termination)
