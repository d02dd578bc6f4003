"""The planner-based policies: `PlannerPolicy`, the CasADi planner (planner.Planner) on a
forecaster's predictions, as a `Policy` (pioformer-, ctn-, cv-, static-planner,
pioformer-planner-dipp; the oracle's in oracle.py).

One step: forecast every agent of the scene -> plan on the route's reference line(s)
(`LinePlanner`: the ego's lane and, when useful, its neighbours) -> the plan's first control.
The planner sees every vehicle within the perception range (closed_loop_config.PerceptionConfig, 180 m):
the forecaster's own forecasts for its 50 m crop, constant velocity beyond it
(predictors.forecasts_in_range); the log keeps the forecaster's own rows.
A planner exception keeps driving on the previous plan shifted by one step (braking in lane if
there is none), with a "solver_error" event and the fallback FALLBACK_EXCEPTION. Every fallback
the planner returns is logged as a "planner_fallback" event with its reason. In the planner's
contingency mode (PlannerConfig.mode = "contingency"), every step whose plan is a contingency tree
or whose tree failed its check also logs a CONTINGENCY_EVENT (`contingency_event`): what the tree
covered, or that it fell back (sim/evaluation/metrics.py counts both per episode).
Given an `input_recording` (planner.bench_inputs.InputRecording), the policy records every plan()
call's input and warm-start key into it, each reset starting a new episode (the planner benchmark
on recorded inputs, sim/bench/planner_recorded.py); it plans the same with or without one.

The forecaster is any TrajectoryPredictor (`predict(scene) -> Prediction`, rows = the scene's
agents); privileged forecasters (the oracle) override `PlannerPolicy.forecast`, which gets the
whole observation.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, Callable

import numpy as np

from predictor.sample import FUTURE_STEPS
from sim.loop.policies.closed_loop_config import PerceptionConfig
from sim.loop.policies.predictors import forecasts_in_range
from sim.loop.policy import Decision, Observation, Policy, PolicyContext
from sim.scene.route import EgoRoute, RouteLine

#: Braking used when a planner exception leaves no previous plan [m/s^2].
EMERGENCY_DECELERATION = -4.0
#: Name of the fallback an exception in Planner.plan triggers.
FALLBACK_EXCEPTION = "exception_previous_shifted"
#: A fallback's reason is logged as a "planner_fallback" event, cut to this many characters.
FALLBACK_REASON_CHARS = 400
#: The event of a contingency-mode step that planned a tree (`contingency_event`).
CONTINGENCY_EVENT = "contingency_plan"
#: How the contingency planner's reasons for a failed tree begin ("contingency <start>: ..."), first
#: in the fallback reason of the robust plan driven instead (planner/contingency_planner.py).
TREE_REASON_PREFIX = "contingency "


def contingency_event(plan, tree_fallback: str) -> tuple[str, dict[str, Any]] | None:
    """(CONTINGENCY_EVENT, fields) of a contingency-mode plan, None where no tree was planned.

    A driven tree (`plan.contingency`, planner.contingency_planner.ContingencyPlan): "tree" True,
    "covered" the probability its kept scenarios held before the others were merged into them,
    "branched" its branched neighbours, "scenarios" its distinct scenarios, "hard_braking_branches"
    its branches braking past the comfort bound. A tree that failed its check, the robust planner
    driven instead: "tree" False and the plan's fallback, `tree_fallback` where the robust plan is a
    solution, else the robust plan's own (its reason then starts with the tree's,
    TREE_REASON_PREFIX). A step with nothing to branch on plans no tree.
    """
    tree = getattr(plan, "contingency", None)
    if tree is not None:
        scenarios = tree.scenarios
        return CONTINGENCY_EVENT, {
            "tree": True, "covered": float(scenarios.covered), "branched": int(len(scenarios.neighbours)),
            "scenarios": int(len(np.unique(scenarios.assignments, axis=0))),
            "hard_braking_branches": int(len(tree.hard_braking_branches)),
        }
    after_tree = bool(plan.fallback) and (plan.fallback_reason or "").startswith(TREE_REASON_PREFIX)
    if plan.fallback == tree_fallback or after_tree:
        return CONTINGENCY_EVENT, {"tree": False, "fallback": plan.fallback}
    return None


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


def planning_input(scene: dict, prediction, line_pts: np.ndarray, speed: np.ndarray, ego_state: np.ndarray,
                   ego_size: tuple[float, float], previous_control: np.ndarray | None):
    """The planner's input: every predicted agent but the ego as a neighbour, the ego's top mode
    as the initial plan (paper Sec. 4.6)."""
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


def contingency_fallback_name(config) -> str | None:
    """The fallback name of a contingency tree that failed its check, for a planner in contingency
    mode (planner.contingency_planner.FALLBACK_ROBUST); None in the robust mode."""
    from planner.config import MODE_CONTINGENCY

    if getattr(config, "mode", None) != MODE_CONTINGENCY:
        return None
    from planner.contingency_planner import FALLBACK_ROBUST

    return FALLBACK_ROBUST


def line_key(line: RouteLine) -> str:
    return "|".join(map(str, line.lanes[0]))


class LinePlanner:
    """Plans on the current reference line and, when useful, its adjacent lanes' lines.

    `choice` is a LaneChoice (enabled, slow_fraction, hysteresis).
    """

    def __init__(self, planner, route: EgoRoute, choice: LaneChoice) -> None:
        self.planner, self.route, self.choice = planner, route, choice
        self.committed: RouteLine | None = None
        self._s: dict[str, float] = {}

    def _window(self, line: RouteLine, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = line_key(line)
        s, _ = line.project(xy, self._s.get(key))
        self._s[key] = s
        return line.window(s)

    def plan(self, make_input: Callable, ego_xy: np.ndarray, lane_index) -> tuple[Any, int]:
        """(plan, index of its line among the candidates: 0 = the line kept last step)."""
        candidates = self.route.reference_lines(lane_index)
        if self.committed is not None and all(c is not self.committed for c in candidates):
            self.committed = None  # mid lane change towards a line that is no longer adjacent
        primary = self.committed if self.committed is not None else candidates[0]
        pts, speed = self._window(primary, ego_xy)
        best = self.planner.plan(make_input(pts, speed), warm_start_key=line_key(primary))
        best_i, best_line = 0, primary
        slow = best.states[-1, 3] < self.choice.slow_fraction * float(np.min(speed))
        if self.choice.enabled and len(candidates) > 1 and (best.fallback is not None or slow):
            for i, line in enumerate((c for c in candidates if c is not primary), start=1):
                pts, speed = self._window(line, ego_xy)
                plan = self.planner.plan(make_input(pts, speed), warm_start_key=line_key(line))
                better = plan.total_cost < best.total_cost * (1.0 - self.choice.hysteresis)
                if plan.fallback is None and (best.fallback is not None or better):
                    best, best_i, best_line = plan, i, line
        self.committed = best_line
        return best, best_i


class RecordingPlanner:
    """A planner whose plan() calls are recorded (input and warm-start key) before they are planned."""

    def __init__(self, planner, recording) -> None:
        self.planner, self.recording = planner, recording

    def plan(self, inp, warm_start_key: str):
        self.recording.add(inp, warm_start_key)
        return self.planner.plan(inp, warm_start_key=warm_start_key)


class PlannerPolicy(Policy):
    """The planner on a forecaster's predictions (pioformer-, ctn-, cv-, static-planner, dipp, oracle)."""

    drives_ego = True

    def __init__(self, name: str, description: str, forecaster: Any, planner_config: Any = None,
                 lane_choice: LaneChoice = LaneChoice(), perception: PerceptionConfig = PerceptionConfig()) -> None:
        from planner import Planner

        from sim.loop.policies.closed_loop_config import planner_config as closed_loop_config

        self.name, self.description = name, description
        self.forecaster = forecaster
        self.planner_config = planner_config if planner_config is not None else closed_loop_config()
        self.planner = Planner(self.planner_config)
        #: The fallback a failed contingency tree is recorded as; None for the robust mode (no tree events).
        self._tree_fallback = contingency_fallback_name(self.planner_config)
        self.lane_choice = lane_choice
        #: Every vehicle within this distance of the ego is forecast for the planner [m] (checked by PerceptionConfig).
        self.perception_range_m = float(perception.range_m)
        self.context: PolicyContext | None = None
        self._lines: LinePlanner | None = None
        self.previous_plan: np.ndarray | None = None  #: [T, 2] controls of the last decision
        #: Where every plan() call's input is recorded (planner.bench_inputs.InputRecording); None: nowhere.
        self.input_recording: Any = None

    def reset(self, context: PolicyContext) -> None:
        self.context = context
        self.planner.reset()
        planner = self.planner
        if self.input_recording is not None:
            self.input_recording.start_episode(getattr(context.scenario, "name", ""))
            planner = RecordingPlanner(self.planner, self.input_recording)
        self._lines = LinePlanner(planner, context.route, self.lane_choice)
        self.previous_plan = None

    def forecast(self, observation: Observation):
        """The Prediction of the observation's scene (rows = scene agents)."""
        return self.forecaster.predict(observation.scene())

    def act(self, observation: Observation) -> Decision:
        if self.context is None or self._lines is None:
            raise RuntimeError(f"policy {self.name!r}: act() called before reset()")
        scene = observation.scene()
        wide = observation.scene(self.perception_range_m)
        t1 = time.perf_counter()
        prediction = self.forecast(observation)
        seen = forecasts_in_range(prediction, scene, wide)  # rows: the perception range's agents
        t2 = time.perf_counter()
        ego_state = observation.ego_state
        # The control the ego last applied (highway-env's IDM one at takeover, then ours after
        # the simulator's clipping), so the first step's jerk and steering rate are taken against
        # it; the previous plan's first control where the loop knows none.
        applied = observation.previous_control
        if applied is not None and np.all(np.isfinite(applied)):
            prev_u = np.asarray(applied, np.float64)
        else:
            prev_u = None if self.previous_plan is None else self.previous_plan[0]
        size = self.context.ego_size

        def make_input(pts, speed):
            return planning_input(wide, seen, pts, speed, ego_state, size, prev_u)

        events = []
        try:
            plan, ref_index = self._lines.plan(make_input, ego_state[:2], observation.ego_lane_index)
            controls, states, fallback = plan.controls, plan.states, (plan.fallback or "")
            cost, iters = plan.total_cost, plan.iterations
            if plan.fallback:  # why, in the log (the per-step arrays hold only the fallback's name)
                events.append(("planner_fallback", {"fallback": plan.fallback,
                                                    "reason": (plan.fallback_reason or "")[:FALLBACK_REASON_CHARS]}))
            if self._tree_fallback is not None:
                tree_event = contingency_event(plan, self._tree_fallback)
                if tree_event is not None:
                    events.append(tree_event)
        except Exception as exc:  # noqa: BLE001 - any planner failure: keep driving on the fallback
            events.append(("solver_error", {"error": f"{type(exc).__name__}: {exc}"}))
            if self.previous_plan is not None:
                controls = np.vstack([self.previous_plan[1:], self.previous_plan[-1:]])
            else:
                controls = np.tile([EMERGENCY_DECELERATION, 0.0], (FUTURE_STEPS, 1))
            states, fallback, cost, iters, ref_index = None, FALLBACK_EXCEPTION, float("nan"), -1, -1
        t3 = time.perf_counter()
        self.previous_plan = np.asarray(controls, np.float64)
        return Decision(
            control=self.previous_plan[0].copy(), prediction=prediction,
            prediction_ids=np.asarray(scene["agent_id"]), plan_states=states, plan_cost=float(cost),
            plan_iterations=int(iters), plan_reference=int(ref_index), fallback=fallback,
            timings={"extract": observation.extract_s, "predict": t2 - t1, "plan": t3 - t2}, events=events,
        )

    def metadata(self) -> dict[str, Any]:
        from sim.loop.policies.predictors import checkpoint_checksum

        return super().metadata() | {
            "predictor": getattr(self.forecaster, "name", None),
            "checkpoint_sha256": checkpoint_checksum(self.forecaster),
            "planner_config": asdict(self.planner_config), "lane_choice": asdict(self.lane_choice),
            "perception_range_m": self.perception_range_m,
        }
