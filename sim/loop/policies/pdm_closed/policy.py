"""The PDM-Closed policies (tuplan_garage's PDMClosedPlanner): `pdm-closed` and `pdm-closed-pioformer`.

Each step:
1. Forecasts: every vehicle within the perception radius at constant velocity (forecast.py),
   over the horizon plus the TTC probes; the learned variant forecasts the agents its predictor
   sees with that predictor (all modes by probability; its 3 s continued at each mode's last
   velocity) and the rest at constant velocity.
2. Proposals: the centre line of the ego's lane continued along its route (EgoRoute's first
   reference line, centre_line.py) and its lateral offsets, IDM along each for each target speed,
   following the constant-velocity forecasts, each reference tracked by nuPlan's LQR tracker on
   nuPlan's lagged bicycle from the ego's state and last control (proposals.py).
3. Scores: the published terms of each proposal against the forecasts (scorer.py), over the boxes'
   lane areas (ego_areas.py).
4. The best-scoring proposal's first control (the lagged bicycle's acceleration and steering angle
   after one step) is driven; the emergency brake (emergency_brake.py) replaces it when that
   proposal meets an at-fault collision within 2 s at up to 5 m/s (the step's fallback then reads
   "emergency_brake" and an event is logged).
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any

import numpy as np

from motion.bicycle import HIGHWAY_ENV_WHEELBASE, centre_from_rear_axle
from motion.boxes import box_corners
from predictor.prediction import Prediction
from predictor.sample import FUTURE_STEPS
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.config import PdmConfig
from sim.loop.policies.pdm_closed.ego_areas import LaneStrips
from sim.loop.policies.pdm_closed.emergency_brake import brake_states, needs_emergency_brake
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.proposals import Proposals, simulate_proposals
from sim.loop.policies.pdm_closed.scorer import TTC_PROBE_STEPS, Scores, choose_proposal, score_proposals
from sim.loop.policies.planner_based import line_key
from sim.loop.policy import Decision, Observation, Policy, PolicyContext


class PdmClosedPolicy(Policy):
    """PDM-Closed (`pdm-closed`), or with `scoring_predictor` its variant scored on that predictor's
    forecasts (`pdm-closed-pioformer`); the name and description are the registry's."""

    drives_ego = True

    def __init__(self, scoring_predictor: Any = None, config: PdmConfig = PdmConfig(),
                 wheelbase: float = HIGHWAY_ENV_WHEELBASE) -> None:
        from predictor.baselines import ConstantVelocityPredictor

        self.config = config
        self.wheelbase = wheelbase
        self.scoring_predictor = scoring_predictor
        self.forecast_steps = config.horizon_steps + max(TTC_PROBE_STEPS)
        self._cv = ConstantVelocityPredictor(future_steps=self.forecast_steps)
        self.context: PolicyContext | None = None
        self._strips: LaneStrips | None = None
        self._s: dict[str, float] = {}  # arc length of the ego on each centre line, tracked

    def reset(self, context: PolicyContext) -> None:
        self.context = context
        self._strips = LaneStrips.from_lane_map(context.lanes, self.config.lane_spacing_m,
                                                self.config.drivable_tolerance_m)
        self._s = {}

    def _centre_line(self, observation: Observation) -> tuple[CentreLine, tuple]:
        """The window of the ego's lane continued along the route (EgoRoute's first reference line),
        and the lanes that line passes."""
        line = self.context.route.reference_lines(observation.ego_lane_index)[0]
        key = line_key(line)
        s, _ = line.project(observation.ego_state[:2], self._s.get(key))
        self._s[key] = s
        pts, limit = line.window(s)
        return CentreLine.build(pts, limit), tuple(line.lanes)

    def _forecasts(self, observation: Observation) -> tuple[Any, Forecast, Forecast, dict]:
        """(the prediction to log, the constant-velocity forecasts IDM follows, the forecasts scored, the scene logged)."""
        wide = observation.scene(self.config.perception_radius_m)
        cv = self._cv.predict(wide)
        leaders = Forecast.from_prediction(cv, wide, self.forecast_steps, self.context.step_s)
        if self.scoring_predictor is None:
            return cv, leaders, leaders, wide
        scene = observation.scene()
        shown = self.scoring_predictor.predict(scene)
        scored = Forecast.from_prediction(shown, scene, self.forecast_steps, self.context.step_s).merged_with(leaders)
        return shown, leaders, scored, scene

    def _score(self, proposals: Proposals, forecast: Forecast, lanes: tuple) -> Scores:
        length, width = self.context.ego_size
        st = proposals.states
        corners = box_corners(st[..., :2], st[..., 2], length, width)
        areas = self._strips.box_areas(corners, st[..., :2], st[..., 2], proposals.bicycle[..., :2],
                                       self._strips.codes_of_roads(lanes))
        return score_proposals(proposals, forecast, areas, self.context.ego_size, self.context.step_s)

    def act(self, observation: Observation) -> Decision:
        if self.context is None:
            raise RuntimeError(f"policy {self.name!r}: act() called before reset()")
        cfg, ctx = self.config, self.context
        t1 = time.perf_counter()
        shown, leaders, forecast, scene = self._forecasts(observation)
        t2 = time.perf_counter()
        line, lanes = self._centre_line(observation)
        previous = observation.previous_control
        previous = np.zeros(2) if previous is None else np.asarray(previous, np.float64)
        max_steering = float(np.min(np.abs(ctx.control_bounds.steering_range)))
        proposals = simulate_proposals(observation.ego_state, previous, line, leaders, cfg, ctx.ego_size,
                                       max_steering, ctx.step_s, self.wheelbase)
        scores = self._score(proposals, forecast, lanes)
        best = choose_proposal(scores)
        braking = needs_emergency_brake(scores, best, float(proposals.bicycle[best, 0, 3]), cfg.emergency_brake,
                                        ctx.step_s)
        if braking:
            bicycle = brake_states(proposals.bicycle[best, 0], cfg, ctx.step_s, self.wheelbase, max_steering)
            control, plan = bicycle[1, 4:6].copy(), centre_from_rear_axle(bicycle, self.wheelbase)
        else:
            control, plan = proposals.controls[best, 0].copy(), proposals.states[best]
        t3 = time.perf_counter()
        logged = Prediction(traj=np.asarray(shown.traj)[:, :, :FUTURE_STEPS], probs=np.asarray(shown.probs),
                            predicted=np.asarray(shown.predicted), scales=None)
        events = [("emergency_brake", {"time_to_collision_s": float(scores.collision_step[best] * ctx.step_s)})] \
            if braking else []
        return Decision(  # the plan's cost is 1 - its PDM score
            control=control, prediction=logged, prediction_ids=np.asarray(scene["agent_id"]),
            plan_states=plan[1:FUTURE_STEPS + 1], plan_cost=float(1.0 - scores.total[best]), plan_iterations=0,
            plan_reference=0, fallback="emergency_brake" if braking else "", events=events,
            timings={"extract": observation.extract_s, "predict": t2 - t1, "plan": t3 - t2},
            info={"proposal": best, "offset_m": float(proposals.offsets[best]), "emergency_brake": braking,
                  "target_speed_mps": float(proposals.target_speeds[best]), "scores": scores},
        )

    def metadata(self) -> dict[str, Any]:
        from sim.loop.policies.predictors import checkpoint_checksum

        return super().metadata() | {
            "predictor": getattr(self.scoring_predictor, "name", "cv"),
            "checkpoint_sha256": checkpoint_checksum(self.scoring_predictor),
            "pdm_config": asdict(self.config),
        }
