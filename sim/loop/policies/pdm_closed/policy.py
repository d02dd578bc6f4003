"""The PDM-Closed policies (tuplan_garage's PDMClosedPlanner): `pdm-closed` and `pdm-closed-pioformer`.

Each step:
1. Forecasts: every vehicle within the perception radius at constant velocity (forecast.py); the
   learned variant forecasts the agents its predictor sees with that predictor (all modes by
   probability; its 3 s continued to PDM's 4 s at each mode's last velocity) and the rest at
   constant velocity.
2. Proposals: the centre line of the ego's lane continued along its route (EgoRoute's first
   reference line, centre_line.py), each offset and target speed simulated over the horizon
   (proposals.py), IDM following the constant-velocity forecasts.
3. Scores: nuPlan's closed-loop terms of each proposal against the forecasts (scorer.py).
4. The best-scoring proposal's first control is driven.
"""
from __future__ import annotations

import time
from dataclasses import asdict
from typing import Any

import numpy as np

from planner.config import HIGHWAY_ENV_WHEELBASE
from predictor.prediction import Prediction
from predictor.sample import FUTURE_STEPS
from sim.loop.policies.pdm_closed.centre_line import CentreLine
from sim.loop.policies.pdm_closed.config import PdmConfig
from sim.loop.policies.pdm_closed.forecast import Forecast
from sim.loop.policies.pdm_closed.proposals import simulate_proposals
from sim.loop.policies.pdm_closed.scorer import choose_proposal, score_proposals
from sim.loop.policies.planner_based import line_key
from sim.loop.policy import Decision, Observation, Policy, PolicyContext
from sim.rules.drivable_area import DrivableArea


class PdmClosedPolicy(Policy):
    """PDM-Closed (`pdm-closed`), or with `scoring_predictor` its variant scored on that predictor's
    forecasts (`pdm-closed-pioformer`); the name and description are the registry's."""

    drives_ego = True

    def __init__(self, scoring_predictor: Any = None, config: PdmConfig = PdmConfig()) -> None:
        from predictor.baselines import ConstantVelocityPredictor

        self.config = config
        self.scoring_predictor = scoring_predictor
        self._cv = ConstantVelocityPredictor(future_steps=config.horizon_steps)
        self.context: PolicyContext | None = None
        self._drivable: DrivableArea | None = None
        self._s: dict[str, float] = {}  # arc length of the ego on each centre line, tracked

    def reset(self, context: PolicyContext) -> None:
        self.context = context
        self._drivable = DrivableArea.from_network(context.network, self.config.drivable_spacing_m,
                                                   self.config.drivable_tolerance_m)
        self._s = {}

    def _centre_line(self, observation: Observation) -> CentreLine:
        """The window of the ego's lane continued along the route (EgoRoute's first reference line)."""
        line = self.context.route.reference_lines(observation.ego_lane_index)[0]
        key = line_key(line)
        s, _ = line.project(observation.ego_state[:2], self._s.get(key))
        self._s[key] = s
        pts, limit = line.window(s)
        return CentreLine.build(pts, limit)

    def act(self, observation: Observation) -> Decision:
        if self.context is None:
            raise RuntimeError(f"policy {self.name!r}: act() called before reset()")
        cfg, ctx = self.config, self.context
        wide = observation.scene(cfg.perception_radius_m)
        scene = wide if self.scoring_predictor is None else observation.scene()
        t1 = time.perf_counter()
        cv = self._cv.predict(wide)
        leaders = Forecast.from_prediction(cv, wide, cfg.horizon_steps, ctx.step_s)
        shown, forecast = cv, leaders
        if self.scoring_predictor is not None:
            shown = self.scoring_predictor.predict(scene)
            forecast = Forecast.from_prediction(shown, scene, cfg.horizon_steps, ctx.step_s).merged_with(leaders)
        t2 = time.perf_counter()
        line = self._centre_line(observation)
        state0 = observation.ego_state
        steering = tuple(ctx.control_bounds.steering_range)
        proposals = simulate_proposals(state0, line, leaders, cfg, ctx.ego_size, steering, ctx.step_s,
                                       HIGHWAY_ENV_WHEELBASE)
        scores = score_proposals(proposals, forecast, line, self._drivable, ctx.ego_size, ctx.step_s)
        best = choose_proposal(scores, proposals)
        t3 = time.perf_counter()
        logged = Prediction(traj=np.asarray(shown.traj)[:, :, :FUTURE_STEPS], probs=np.asarray(shown.probs),
                            predicted=np.asarray(shown.predicted), scales=None)
        return Decision(  # the plan's cost is 1 - its PDM score
            control=proposals.controls[best, 0].copy(), prediction=logged,
            prediction_ids=np.asarray(scene["agent_id"]), plan_states=proposals.states[best, 1:FUTURE_STEPS + 1],
            plan_cost=float(1.0 - scores.total[best]), plan_iterations=0, plan_reference=0, fallback="",
            timings={"extract": observation.extract_s, "predict": t2 - t1, "plan": t3 - t2},
            info={"proposal": best, "offset_m": float(proposals.offsets[best]),
                  "target_speed_mps": float(proposals.target_speeds[best]), "scores": scores},
        )

    def metadata(self) -> dict[str, Any]:
        from sim.loop.policies.predictors import checkpoint_checksum

        return super().metadata() | {
            "predictor": getattr(self.scoring_predictor, "name", "cv"),
            "checkpoint_sha256": checkpoint_checksum(self.scoring_predictor),
            "pdm_config": asdict(self.config),
        }
