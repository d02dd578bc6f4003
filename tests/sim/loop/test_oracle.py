"""The oracle's forecast is what highway-env then does: a copy of the live scene rolled forward."""
import numpy as np
import pytest

from scenarios import get_scenario
from sim.loop.policies.oracle import OracleConfig, OracleForecaster, continue_at_constant_velocity, rollout_scene
from sim.loop.policy import Observation
from sim.scene.env import PRISTINE_CONSTANTS, ClassConstantGuard
from tests.sim.loop.policy_driver import start


class _Driven:
    """A policy stub for policy_driver.start: drives the ego, keeps nothing."""

    drives_ego = True

    def reset(self, context):
        self.context = context


def _plan(steps: int = 30) -> np.ndarray:
    t = np.arange(steps)
    return np.stack([0.8 * np.sin(t / 6.0), 0.015 * np.cos(t / 8.0)], axis=1)  # [T, 2] a, delta


@pytest.mark.parametrize("scenario", ["highway", "intersection"])
def test_forecast_equals_what_happens_when_the_ego_follows_its_plan(scenario):
    env = start(get_scenario(scenario), 7, _Driven())
    controls = _plan()
    forecaster = OracleForecaster(OracleConfig(ego_collides=True))
    obs = Observation(env=env, step=env.step_index)
    prediction = forecaster.predict(obs, controls)
    ids = np.asarray(obs.scene()["agent_id"])
    assert prediction.traj.shape == (len(ids), 1, 30, 2) and prediction.predicted.sum() >= 2
    np.testing.assert_array_equal(prediction.probs[prediction.predicted], 1.0)
    live_before = {vid: v.position.copy() for vid, v in env.vehicles_by_id().items()}

    bounds = env.control_bounds()
    real = {int(i): np.full((30, 2), np.nan) for i in ids}
    for t in range(30):
        env.step(bounds.to_normalised(*controls[t]))
        for vid, v in env.vehicles_by_id().items():
            if vid in real:
                real[vid][t] = v.position
    assert not env.ego.crashed
    compared = 0
    for row, vid in enumerate(ids):
        if not prediction.predicted[row]:
            continue
        seen = np.all(np.isfinite(real[int(vid)]), axis=1)  # the intersection removes vehicles at its exits
        np.testing.assert_allclose(prediction.traj[row, 0][seen], real[int(vid)][seen], atol=1e-6, rtol=0)
        compared += int(seen.sum())
    assert compared >= 60
    # The ego's row (compared above too) is the ego following the plan; the forecast left the live scene
    # where it was, so the real steps moved the vehicles.
    assert any(np.linalg.norm(real[v][-1] - live_before[v]) > 1.0 for v in real if v in live_before)


def test_rollout_runs_under_the_scenes_constants_and_restores_the_pristine_ones():
    from highway_env.vehicle.behavior import IDMVehicle

    env = start(get_scenario("intersection"), 3, _Driven())
    seen = []
    original_step = type(env.env).step

    def spy(self, action):
        seen.append(IDMVehicle.DISTANCE_WANTED)
        return original_step(self, action)

    type(env.env).step = spy
    try:
        rollout_scene(env, _plan(), steps=3)
    finally:
        type(env.env).step = original_step
    assert seen and all(d == env._constants[IDMVehicle]["DISTANCE_WANTED"] for d in seen)
    assert seen[0] != PRISTINE_CONSTANTS[IDMVehicle]["DISTANCE_WANTED"]  # the intersection's own value
    assert ClassConstantGuard.snapshot()[IDMVehicle] == PRISTINE_CONSTANTS[IDMVehicle]


def test_reused_rollout_is_the_fresh_one_shifted_and_vanished_vehicles_continue():
    env = start(get_scenario("highway"), 5, _Driven())
    forecaster = OracleForecaster(OracleConfig(reforecast_every=3))
    first = forecaster.predict(Observation(env=env, step=env.step_index), _plan())
    assert forecaster.last_rollout_s > 0
    bounds = env.control_bounds()
    env.step(bounds.to_normalised(*_plan()[0]))
    second = forecaster.predict(Observation(env=env, step=env.step_index), _plan())
    assert forecaster.last_rollout_s == 0.0  # reused
    np.testing.assert_allclose(second.traj[:, 0, :-1], first.traj[:, 0, 1:])
    track = np.array([[1.0, 0.0], [2.0, 0.0], [np.nan, np.nan], [np.nan, np.nan]])
    np.testing.assert_allclose(continue_at_constant_velocity(track, np.zeros(2)), [[1, 0], [2, 0], [3, 0], [4, 0]])


def test_bad_controls_and_config_name_the_field():
    with pytest.raises(ValueError, match="reforecast_every"):
        OracleConfig(reforecast_every=0)
    env = start(get_scenario("highway"), 5, _Driven())
    with pytest.raises(ValueError, match=r"\[>= 30, 2\]"):
        rollout_scene(env, np.zeros((5, 2)))
