"""`oracle-planner`: the same planner fed privileged forecasts, the ceiling of what a predictor can buy.

The oracle's forecast of a step is what highway-env itself would do next: a copy of the live
scene (a deep copy of the highway-env environment, the static road network shared) is stepped
FORECAST_STEPS times (3 s at 10 Hz) with highway-env's own behaviour models for every other
vehicle, the ego following its previous plan (the plan's controls applied to the copied ego
through the continuous action, exactly as the loop applies them), and every scene agent gets
one mode with probability 1: its positions in the copy. The copy is stepped under the scene's
own class constants (SceneEnv's process-state guard), so a copy of an intersection does not
change, nor see, another scene's IDM parameters.

By default the copied ego does not collide (`OracleConfig.ego_collides`): a contact with the
ego's stale plan would stop the other car in the copy (highway-env stops crashed vehicles), a
forecast no real driver makes. Other vehicles still see and react to the copied ego.

Where a vehicle leaves the copy mid-forecast (the intersection removes vehicles at its exits),
its forecast is continued at its last forecast velocity. Re-forecasting every
`OracleConfig.reforecast_every` steps reuses the last rollout shifted by the steps since,
continued at constant velocity at the end; vehicles it lacks (just spawned) get the
constant-velocity forecast.
"""
from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from predictor.prediction import Prediction
from predictor.sample import FUTURE_STEPS
from sim.loop.policies.planner_based import PlannerPolicy
from sim.loop.policy import Observation, PolicyContext

#: The oracle forecasts as far as the predictors do: 3 s at 10 Hz.
FORECAST_STEPS = FUTURE_STEPS
#: Re-forecast every 2 steps (0.2 s), the step between reusing the rollout shifted by one step. A 30-step
#: rollout costs 0.11-0.29 s of CPU (intersection-highway-dense) but 0.3-0.9 s of wall time on the shared
#: 2 cores, so re-forecasting every step came to 1.0 s a step in highway-dense; every 2nd step halves it.
DEFAULT_REFORECAST_EVERY = 2


@dataclass(frozen=True)
class OracleConfig:
    #: Roll a fresh copy every this many steps; in between, the last rollout shifted.
    reforecast_every: int = DEFAULT_REFORECAST_EVERY
    #: Whether the copied ego collides with the others in the rollout (see the module docstring).
    ego_collides: bool = False
    steps: int = FORECAST_STEPS

    def __post_init__(self) -> None:
        for name in ("reforecast_every", "steps"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"OracleConfig.{name}={value!r} must be an int >= 1, e.g. 1")


def fork_env(env) -> Any:
    """A deep copy of the SceneEnv's highway-env environment; the static road network (graph and
    lanes) is shared, not copied, and the viewer is dropped (highway-env's __deepcopy__)."""
    network = env.road.network
    memo: dict[int, Any] = {id(network): network, id(network.graph): network.graph}
    for lane in network.lanes_list():
        memo[id(lane)] = lane
    return copy.deepcopy(env.env, memo)


def rollout_scene(env, controls: np.ndarray | None, steps: int = FORECAST_STEPS,
                  ego_collides: bool = False) -> dict[int, np.ndarray]:
    """{vehicle id: [steps, 2] positions after each step (NaN while absent)} of a copy of the live
    scene stepped `steps` times, the copied ego applying `controls` [>= steps, 2] (physical a, delta;
    None: zero controls) through the continuous action; the live scene is not touched.

    With the ego on highway-env's IDM (`env.ego_is_idm`) the road drives the copied ego instead.
    """
    from sim.scene.env import ID_ATTR

    if controls is not None:
        controls = np.asarray(controls, np.float64)
        if controls.ndim != 2 or controls.shape[1] != 2 or len(controls) < steps:
            raise ValueError(f"oracle rollout: controls must be [>= {steps}, 2] (a, delta), got {controls.shape}")
    bounds = env.control_bounds()
    out: dict[int, np.ndarray] = {}
    with env._scene_constants():  # the scene's own IDM constants (sim/scene/env.py ClassConstantGuard)
        twin = fork_env(env)
        if not ego_collides:
            twin.vehicle.collidable = False
        for t in range(steps):
            action = None
            if not env.ego_is_idm:
                a, delta = (0.0, 0.0) if controls is None else controls[t]
                action = bounds.to_normalised(float(a), float(delta))
            twin.step(action)
            for v in twin.road.vehicles:
                vid = getattr(v, ID_ATTR, None)
                if vid is None:  # spawned inside the forecast: not a scene agent
                    continue
                track = out.get(vid)
                if track is None:
                    track = out[vid] = np.full((steps, 2), np.nan)
                track[t] = v.position
    return out


def continue_at_constant_velocity(track: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Fill a forecast track's NaN steps [T, 2] after its last finite one at the last finite
    velocity (from `start` [2], the position now, where only one step is finite)."""
    track = np.array(track, np.float64)
    finite = np.all(np.isfinite(track), axis=1)
    if finite.all():
        return track
    if not finite.any():
        return np.full_like(track, np.nan)
    last = int(np.flatnonzero(finite)[-1])
    before = track[last - 1] if last >= 1 and finite[last - 1] else np.asarray(start, np.float64)
    velocity = track[last] - before
    ahead = np.arange(1, len(track) - last)[:, None]
    track[last + 1:] = track[last] + velocity * ahead
    return track


class OracleForecaster:
    """Privileged forecasts of a live scene: highway-env rolled forward (see the module docstring)."""

    name = "oracle"

    def __init__(self, config: OracleConfig = OracleConfig()) -> None:
        from predictor.baselines import ConstantVelocityPredictor

        self.config = config
        self._cv = ConstantVelocityPredictor()
        self._rollout: dict[int, np.ndarray] | None = None
        self._rollout_step = -1
        #: Seconds the last fresh rollout took (0 for a reused one).
        self.last_rollout_s = 0.0

    def reset(self) -> None:
        self._rollout, self._rollout_step = None, -1

    def predict(self, observation: Observation, ego_controls: np.ndarray | None) -> Prediction:
        """The oracle's Prediction for the observation's scene (rows = scene agents; one mode, p = 1).

        traj [N agents, 1 mode, T steps, 2]; agents not on the road now are not predicted.
        """
        scene = observation.scene()
        cfg = self.config
        T = cfg.steps
        elapsed = observation.step - self._rollout_step
        self.last_rollout_s = 0.0
        if self._rollout is None or elapsed >= cfg.reforecast_every or elapsed < 0:
            t0 = time.perf_counter()
            self._rollout = rollout_scene(observation.env, ego_controls, T, cfg.ego_collides)
            self.last_rollout_s = time.perf_counter() - t0
            self._rollout_step, elapsed = observation.step, 0
        ids = np.asarray(scene["agent_id"])
        now = observation.env.vehicles_by_id()
        cv = None  # the constant-velocity forecast, for vehicles the rollout lacks (spawned since)
        traj = np.full((len(ids), 1, T, 2), np.nan)
        predicted = np.zeros(len(ids), bool)
        for row, vid in enumerate(ids):
            vehicle = now.get(int(vid))
            if vehicle is None:
                continue
            track = self._rollout.get(int(vid))
            if track is None:
                cv = self._cv.predict(scene) if cv is None else cv
                traj[row, 0] = cv.traj[row, 0, :T]
            else:
                full = continue_at_constant_velocity(
                    np.vstack([track, np.full((elapsed, 2), np.nan)]), vehicle.position)
                traj[row, 0] = full[elapsed:elapsed + T]
            predicted[row] = bool(np.all(np.isfinite(traj[row])))
        probs = np.where(predicted[:, None], 1.0, np.nan)
        traj[~predicted] = np.nan
        return Prediction(traj=traj, probs=probs, predicted=predicted, scales=None)


class OraclePlannerPolicy(PlannerPolicy):
    """The closed-loop planner on the oracle's forecasts (`oracle-planner`)."""

    def __init__(self, planner_config: Any = None, config: OracleConfig = OracleConfig()) -> None:
        super().__init__("", "", OracleForecaster(config), planner_config)  # name, description: the registry's

    def reset(self, context: PolicyContext) -> None:
        super().reset(context)
        self.forecaster.reset()

    def forecast(self, observation: Observation) -> Prediction:
        """The oracle's forecast, the ego following its previous plan shifted by the step since
        (its last control repeated to the forecast's length); zero controls before the first plan."""
        plan, steps = self.previous_plan, self.forecaster.config.steps
        shifted = None
        if plan is not None:
            shifted = np.vstack([plan[1:], np.repeat(plan[-1:], max(1, steps - len(plan) + 1), axis=0)])
        return self.forecaster.predict(observation, shifted)

    def metadata(self) -> dict[str, Any]:
        from dataclasses import asdict

        return super().metadata() | {"oracle_config": asdict(self.forecaster.config)}
