"""Pioformer model: invariance, hyperedge search, batching, parameter counts, bad input."""
import itertools

import numpy as np
import pytest
import torch

from predictor.baselines import ConstantVelocityPredictor
from predictor.config import ModelConfig
from predictor.data import collate, scene_tensors
from predictor.hyper_interactor import (
    cosine_affinity, exhaustive_hyperedges, greedy_hyperedges, search_hyperedges, subset_score, topk_hyperedges,
)
from predictor.inference import PioformerPredictor
from predictor.pioformer import Pioformer, stage_totals
from predictor.sample import SampleError, history_only
from predictor.synthetic import synthetic_scene


@pytest.fixture(scope="module")
def model():
    torch.manual_seed(0)
    return Pioformer(ModelConfig()).eval()


def test_ctn_parameters_match_hivt64():
    totals = stage_totals(Pioformer(ModelConfig()))
    assert abs(totals[1] / 653_369 - 1) < 0.05
    assert totals[1] < totals[2] < totals[3]


@pytest.mark.parametrize("variant", ["pioformer", "gnn", "no-tpn"])
def test_rotation_translation_invariance(model, variant):
    torch.manual_seed(1)
    m = model if variant == "pioformer" else Pioformer(ModelConfig(variant=variant)).eval()
    pred = PioformerPredictor(model=m, stage=m.max_stage)
    theta, shift = 0.9, np.array([37.0, -21.0])
    a = pred.predict(history_only(synthetic_scene(7, seed=3)))
    b = pred.predict(history_only(synthetic_scene(7, seed=3, heading=theta, offset=tuple(shift))))
    rot = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
    assert a.predicted.tolist() == b.predicted.tolist() and a.predicted.any()
    ok = a.predicted
    np.testing.assert_allclose(a.traj[ok] @ rot.T + shift, b.traj[ok], atol=1e-4)
    np.testing.assert_allclose(a.probs[ok], b.probs[ok], atol=1e-4)
    assert np.isnan(a.traj[~ok]).all()


def test_prediction_contract(model):
    scene = history_only(synthetic_scene(9, seed=5))
    p = PioformerPredictor(model=model, stage=3).predict(scene)
    assert p.traj.shape == (9, 6, 30, 2) and p.probs.shape == (9, 6) and p.scales.shape == (9, 6, 30, 2)
    np.testing.assert_allclose(p.probs[p.predicted].sum(1), 1.0, atol=1e-6)
    assert (p.scales[p.predicted] > 0).all()


def test_batched_scenes_of_different_sizes_match_single(model):
    scenes = [scene_tensors(synthetic_scene(n, seed=n), 50.0) for n in (3, 11, 6)]
    with torch.no_grad():
        together = model(collate(scenes)).final()[0]
        alone = [model(collate([s])).final()[0] for s in scenes]
    np.testing.assert_allclose(together.numpy(), torch.cat(alone, 1).numpy(), atol=1e-4)


@pytest.mark.parametrize("m", [2, 4, 5, 7, 9])
def test_exhaustive_search_matches_brute_force(m):
    torch.manual_seed(m)
    abs_a = cosine_affinity(torch.randn(m, 6)).abs()
    found = exhaustive_hyperedges(abs_a, 4)
    size = min(4, m)
    for i in range(m):
        best = max(subset_score(abs_a, torch.tensor([c]))[0].item()
                   for c in itertools.combinations(range(m), size) if i in c)
        assert found[i, 0] == i and len(set(found[i].tolist())) == size
        assert subset_score(abs_a, found[i:i + 1])[0].item() == pytest.approx(best, abs=1e-5)
    for approx in (greedy_hyperedges(abs_a, 4), topk_hyperedges(abs_a, 4)):  # feasible, never better
        assert (approx[:, 0] == torch.arange(m)).all()
        assert (subset_score(abs_a, approx) <= subset_score(abs_a, found) + 1e-5).all()


def test_auto_search_switches_to_greedy_above_threshold():
    abs_a = cosine_affinity(torch.randn(20, 6)).abs()
    assert torch.equal(search_hyperedges(abs_a, 4, "auto", 12), greedy_hyperedges(abs_a, 4))
    assert torch.equal(search_hyperedges(abs_a[:8, :8], 4, "auto", 12), exhaustive_hyperedges(abs_a[:8, :8], 4))


def test_nan_input_rejected_with_agent_and_step(model):
    scene = history_only(synthetic_scene(5, seed=2))
    scene["agent_pos"] = scene["agent_pos"].copy()
    scene["agent_pos"][3, 12, 1] = np.inf
    for predictor in (PioformerPredictor(model=model, stage=3), ConstantVelocityPredictor()):
        with pytest.raises(SampleError, match=r"agent 3 .* step 12"):
            predictor.predict(scene)


def test_constant_velocity_extrapolates():
    scene = history_only(synthetic_scene(4, seed=1))
    p = ConstantVelocityPredictor().predict(scene)
    pos, valid = scene["agent_pos"], scene["agent_valid"]
    v = pos[0, 19] - pos[0, 18]
    np.testing.assert_allclose(p.traj[0, 0, 9], pos[0, 19] + 10 * v, rtol=1e-5)
    assert (p.traj[0] == p.traj[0, :1]).all() and p.probs[0] == pytest.approx([1 / 6] * 6)
