"""The closed loop's policy seam (nuPlan's planner interface): `Policy.reset` once per episode,
`Policy.act(observation) -> Decision` once per 0.1 s step.

The episode loop owns the simulator; a policy only decides. Per episode the loop builds a
`PolicyContext` (the scenario, the seed and the scene's static parts: road network, lane map,
the ego's route, its size, the continuous action's bounds) and calls `reset(context)`. From the
takeover step on it hands the policy an `Observation` each step and applies the `Decision`:

* `policy.drives_ego` True: the loop makes the ego the continuous kinematic vehicle
  (`SceneEnv.make_ego_controlled`) at takeover and applies `decision.control`, the physical
  (acceleration [m/s^2], front-wheel steering [rad]) pair, through `ControlBounds.to_normalised`;
* `policy.drives_ego` False (the IDM ego): `decision.control` is None and the loop calls
  `env.step(None)`, so highway-env's own model drives the ego; the loop logs the control the
  ego then applied (`env.ego.action`).

Everything else in a `Decision` (forecast, plan, cost, fallback, timings, events) is what the
episode log records for the step. This module imports neither torch nor highway-env.
"""
from __future__ import annotations

import abc
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.scene.lanes import LaneIndex


@dataclass(frozen=True)
class PolicyContext:
    """What a policy may know about an episode before its first step (static for the episode)."""

    scenario: Any  #: scenarios.Scenario
    seed: int
    network: Any  #: highway-env RoadNetwork (lanes are static)
    lanes: Any  #: sim.scene.lanes.LaneMap of the network
    route: Any  #: sim.scene.route.EgoRoute: the ego's route and its reference lines
    ego_size: tuple[float, float]  #: length, width [m]
    control_bounds: Any  #: sim.scene.env.ControlBounds of the continuous ego
    step_s: float  #: 0.1 s at 10 Hz


@dataclass
class Observation:
    """What the loop hands a policy at one step.

    `env` is the live `SceneEnv`: privileged policies (the oracle) read and copy it; every other
    policy must only read the ego's state and the history through the helpers below.
    `scene()` is the predictor's input (sim.data.extract.scene_from_env, agents within its
    CROP_RADIUS_M of the ego), extracted once per step and radius on first use, its time added to
    `extract_s`; `scene(radius)` crops wider (a rule-based policy's perception range).
    """

    env: Any  #: sim.scene.env.SceneEnv, at the state the decision is made in
    step: int  #: the loop's step index (states recorded so far minus one)
    previous_control: np.ndarray | None = None  #: [2] (a, delta) the ego applied last step (highway-env's IDM one at takeover)
    extract_s: float = 0.0
    _scenes: dict = field(default_factory=dict, repr=False)  # radius (None: the default) -> scene

    @property
    def history(self):
        """sim.scene.env.HistoryBuffer: every vehicle at every step so far."""
        return self.env.history

    @property
    def ego_state(self) -> np.ndarray:
        """[4] x, y, heading, speed of the ego now (centre reference point)."""
        ego = self.env.ego_state()
        return np.array([ego.x, ego.y, ego.heading, ego.speed], np.float64)

    @property
    def ego_lane_index(self) -> LaneIndex | None:
        """The lane highway-env places the ego on now."""
        return self.env.ego_lane_index

    def scene(self, radius: float | None = None) -> dict:
        """The closed-loop scene sample (predictor/sample.py), history only, centred on the ego; agents
        within `radius` [m] of it (None: extract.CROP_RADIUS_M, what the predictors were trained on, with
        its lanes; a wider one, a rule-based policy's or the planner's perception range, has no lanes)."""
        if radius not in self._scenes:
            from sim.data.extract import scene_from_env

            t0 = time.perf_counter()
            # A wider scene is a perception range's agents only: no consumer reads its lanes.
            self._scenes[radius] = (scene_from_env(self.env) if radius is None
                                    else scene_from_env(self.env, radius=radius, lane_radius=0.0))
            self.extract_s += time.perf_counter() - t0
        return self._scenes[radius]


@dataclass
class Decision:
    """One step's decision and what the log keeps of it.

    `prediction` rows are the scene's agents; `prediction_ids` their vehicle ids (the log keeps
    the predicted rows only). `plan_states` is the ego's planned [T, 4] (x, y, psi, v) after each
    step; `plan_reference` the index of the reference line among the step's candidates (0: the
    line kept last step). `fallback` names the fallback the step used: "" for none, None when the
step made no plan (the IDM ego).
    """

    control: np.ndarray | None  #: [2] physical (a [m/s^2], delta [rad]); None: highway-env drives the ego
    prediction: Any = None  #: predictor.prediction.Prediction or None
    prediction_ids: np.ndarray | None = None  #: [N] vehicle id of each prediction row
    plan_states: np.ndarray | None = None  #: [T, 4]
    plan_cost: float = float("nan")
    plan_iterations: int = -1
    plan_reference: int = -1
    fallback: str | None = None
    #: Seconds per part of the decision: "extract", "predict", "plan" (the episode log's columns).
    timings: dict[str, float] = field(default_factory=dict)
    #: (name, fields) events for the episode log, e.g. ("solver_error", {"error": "..."}).
    events: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    #: Policy-specific details (e.g. PDM-Closed's proposal scores); not logged per step by default.
    info: dict[str, Any] = field(default_factory=dict)


class Policy(abc.ABC):
    """An ego policy: `reset(context)` at each episode, `act(observation)` at each step from takeover."""

    #: The name runs, logs and reports use (the registry key).
    name: str = ""
    description: str = ""
    #: True: the policy returns controls for the continuous ego; False: highway-env drives the ego.
    drives_ego: bool = True

    @abc.abstractmethod
    def reset(self, context: PolicyContext) -> None:
        """Start an episode: forget per-episode state (warm starts, previous plans)."""

    @abc.abstractmethod
    def act(self, observation: Observation) -> Decision:
        """The decision for the observation's state."""

    def metadata(self) -> dict[str, Any]:
        """Provenance for the episode's metadata (predictor name, checkpoint checksum, configs);
        a policy with a predictor or a planner overrides the None entries."""
        return {"policy": self.name, "policy_description": self.description, "predictor": None,
                "checkpoint_sha256": None, "planner_config": None}


def context_from_env(env, route) -> PolicyContext:
    """The `PolicyContext` of a reset `SceneEnv` and the ego's `EgoRoute`."""
    ego = env.ego_state()
    return PolicyContext(
        scenario=env.scenario, seed=int(env.seed), network=env.road.network, lanes=env.lanes, route=route,
        ego_size=(ego.length, ego.width), control_bounds=env.control_bounds(), step_s=float(env.dt),
    )
