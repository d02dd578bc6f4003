"""Policy names, parsing, the held-still wrapper and the missing-checkpoint message."""
import numpy as np
import pytest

import predictor
from predictor.baselines import ConstantVelocityPredictor
from sim.loop.policies import predictors
from sim.loop.policies.predictors import StationaryNeighbours, build_predictor
from sim.loop.policies.registry import POLICY_NAMES, build_policy, parse_policies


def test_catalogue_and_parsing():
    assert set(POLICY_NAMES) == {"pioformer-planner", "ctn-planner", "cv-planner", "static-planner", "idm",
                                 "pioformer-planner-dipp", "oracle-planner", "pdm-closed", "pdm-closed-pioformer",
                                 "pioformer-contingency", "ctn-contingency", "oracle-in-modes"}
    assert [p.name for p in parse_policies("cv-planner, idm")] == ["cv-planner", "idm"]
    assert [p.name for p in parse_policies(None)] == ["pioformer-planner", "idm"]
    assert not build_policy("idm").drives_ego
    assert isinstance(build_policy("static-planner").forecaster, StationaryNeighbours)


def test_unknown_policy_lists_the_valid_ones():
    with pytest.raises(ValueError) as info:
        parse_policies("cv-planner,warp-drive")
    assert "warp-drive" in str(info.value) and all(n in str(info.value) for n in POLICY_NAMES)


def _scene():
    t = np.arange(20, dtype=np.float32) * 0.1
    pos = np.stack([np.stack([10 * t, 0 * t], -1), np.stack([20 + 5 * t, 4 + 0 * t], -1)])  # [2, 20, 2]
    return {"agent_pos": pos, "agent_heading": np.zeros((2, 20), np.float32),
            "agent_valid": np.ones((2, 20), bool), "agent_size": np.full((2, 2), [5.0, 2.0], np.float32),
            "agent_id": np.array([0, 1]), "focal": np.int64(0), "ego": np.int64(0),
            "lane_start": np.zeros((1, 2), np.float32), "lane_vec": np.ones((1, 2), np.float32),
            "lane_attr": np.zeros((1, 5), np.float32)}


def test_static_planner_holds_neighbours_still_but_keeps_the_ego_forecast():
    scene = _scene()
    cv = ConstantVelocityPredictor().predict(scene)
    held = StationaryNeighbours(ConstantVelocityPredictor()).predict(scene)
    np.testing.assert_allclose(held.traj[0], cv.traj[0])  # ego: constant velocity (initial plan)
    np.testing.assert_allclose(held.traj[1], np.broadcast_to(scene["agent_pos"][1, -1], held.traj[1].shape))
    np.testing.assert_allclose(held.probs.sum(1), 1.0, rtol=1e-6)


def test_missing_checkpoint_names_the_training_command(monkeypatch):
    def missing(kind, **kwargs):
        raise FileNotFoundError(f"shipped weights {kind}-64.pt not found")

    monkeypatch.setattr(predictor, "load_pretrained", missing)
    for kind, command in (("pioformer", predictors.TRAIN_COMMAND), ("ctn", predictors.CTN_TRAIN_COMMAND)):
        with pytest.raises(FileNotFoundError) as info:
            build_predictor(kind)
        assert command in str(info.value) and "not found" in str(info.value)
