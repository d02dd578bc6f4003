"""One perception range for every policy: the stopping distance it covers, its bad-input check, and
the forecast of the whole range (the forecaster's crop, constant velocity beyond), on hand-made scenes."""
import numpy as np
import pytest

from predictor.baselines import ConstantVelocityPredictor
from predictor.prediction import Prediction
from predictor.sample import history_only
from predictor.synthetic import synthetic_scene
from sim.loop.policies.closed_loop_config import (PERCEPTION_RANGE_M, SCENES_TOP_SPEED_MPS, PerceptionConfig,
                                                  PerceptionRangeError, check_perception_range, stopping_distance_m)
from sim.loop.policies.predictors import forecasts_in_range


def test_the_range_covers_a_stop_from_the_scenes_top_speed():
    # 30 m/s: 1 s of reaction (30 m), then 30^2 / (2 x 3) = 150 m of braking.
    assert stopping_distance_m(30.0) == pytest.approx(180.0)
    assert stopping_distance_m(10.0) == pytest.approx(10.0 + 100.0 / 6.0)
    assert SCENES_TOP_SPEED_MPS == 30.0 and PERCEPTION_RANGE_M == pytest.approx(180.0)
    assert PerceptionConfig().range_m == PERCEPTION_RANGE_M


def test_a_range_below_the_stopping_distance_names_the_field_and_the_fix():
    with pytest.raises(PerceptionRangeError, match=r"PerceptionConfig.range_m=120.*at least 180 m"):
        PerceptionConfig(range_m=120.0)
    with pytest.raises(PerceptionRangeError, match="PdmConfig.perception_radius_m"):
        check_perception_range(50.0, 30.0, field="PdmConfig.perception_radius_m")
    PerceptionConfig(range_m=100.0, top_speed_mps=15.0)  # 15 + 37.5 m: enough


def test_the_policies_see_one_range():
    from sim.loop.policies.pdm_closed.config import PdmConfig

    assert PdmConfig().perception_radius_m == PERCEPTION_RANGE_M


def _scenes():
    """A wide scene of 6 agents and the crop of its first 3 (the same vehicles, ids 10-15)."""
    wide = history_only(synthetic_scene(6, seed=3))
    wide["agent_id"] = np.arange(10, 16)
    wide["ego"] = 0
    near = {k: (v[[2, 0, 1]] if isinstance(v, np.ndarray) and v.ndim and len(v) == 6 else v) for k, v in wide.items()}
    near["ego"] = 1  # agent 10 is row 1 of the crop
    return near, wide


def test_agents_beyond_the_crop_get_constant_velocity_forecasts():
    near, wide = _scenes()
    k, t = 6, 30
    rng = np.random.default_rng(0)
    learned = Prediction(traj=rng.normal(size=(3, k, t, 2)), probs=np.full((3, k), 1.0 / k),
                         predicted=np.array([True, True, False]), scales=np.ones((3, k, t, 2)))
    seen = forecasts_in_range(learned, near, wide)
    assert seen.traj.shape == (6, k, t, 2) and seen.probs.shape == (6, k)
    # Rows 0-2 of the wide scene are the crop's rows 1, 2, 0 (ids 10, 11, 12): the learned rows, verbatim.
    np.testing.assert_array_equal(seen.traj[[0, 1, 2]], learned.traj[[1, 2, 0]])
    np.testing.assert_array_equal(seen.predicted[:3], [True, False, True])
    np.testing.assert_array_equal(seen.scales[:3], learned.scales[[1, 2, 0]])
    # Rows 3-5 (beyond the crop): constant velocity, as the cv predictor forecasts them.
    cv = ConstantVelocityPredictor(num_modes=k, future_steps=t).predict(wide)
    np.testing.assert_array_equal(seen.traj[3:], cv.traj[3:])
    np.testing.assert_array_equal(seen.probs[3:], cv.probs[3:])
    assert (seen.scales[3:] == 0).all()
    # Constant velocity by hand: the last position plus the last step's displacement per step.
    pos = wide["agent_pos"][4]
    np.testing.assert_allclose(seen.traj[4, 0, 0], pos[-1] + (pos[-1] - pos[-2]), atol=1e-4)


def test_a_crop_that_holds_every_agent_is_the_forecast_itself():
    _, wide = _scenes()
    learned = ConstantVelocityPredictor().predict(wide)
    assert forecasts_in_range(learned, wide, wide) is learned
