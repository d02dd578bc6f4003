"""Stage transitions: stage 2 starts from stage 1's output exactly (the TPN as the identity)."""
import torch

from predictor.config import ModelConfig
from predictor.data import collate, scene_tensors
from predictor.pioformer import Pioformer
from predictor.synthetic import synthetic_scene


def test_stage2_first_forward_equals_stage1_output():
    torch.manual_seed(0)
    model = Pioformer(ModelConfig()).eval()
    batch = collate([scene_tensors(synthetic_scene(n, seed=n), 50.0) for n in (3, 8)])
    with torch.no_grad():
        before = model(batch, stage=2).final()
        model.init_tpn_as_ctn()
        stage1 = model(batch, stage=1).final()
        stage2 = model(batch, stage=2).final()
    # Without the initialisation the randomly initialised hyper_proj moves the proposals.
    assert not torch.allclose(before[0], stage1[0])
    for got, want in zip(stage2, stage1):
        assert torch.equal(got, want)


def test_hyper_interactor_learns_after_the_zero_start():
    torch.manual_seed(0)
    model = Pioformer(ModelConfig())
    model.init_tpn_as_ctn()
    batch = collate([scene_tensors(synthetic_scene(6, seed=1), 50.0)])
    loc, _, _ = model(batch, stage=2).final()
    loc.square().mean().backward()
    assert model.hyper_proj.weight.grad.abs().sum() > 0
