"""The classification losses' targets (soft, wta, mixture-nll) on one hand-made agent, and the
controls that isolate: the PRN's offsets held at zero, the plain pairwise graph."""
import math

import pytest
import torch

from predictor.config import ConfigError, LossConfig, ModelConfig
from predictor.decoder import ModeOutput
from predictor.hyper_interactor import HyperInteractor, NeighbourAttention
from predictor.losses import pioformer_loss, soft_cross_entropy_sum, winner_takes_all
from predictor.pioformer import Pioformer, PioformerOutput

TINY = dict(embed_dim=16, num_heads=2, num_temporal_layers=1, num_global_layers=1)


def _one_agent(logits=(1.0, 0.0)):
    """One agent, 2 modes, 2 steps; truth at the origin. Mode 0: errors 1, 1 (ADE 1, FDE 1);
    mode 1: errors 3, 0 (ADE 1.5, FDE 0). The regression winner (summed error) is mode 0, the
    best by FDE mode 1. Scales 1."""
    loc = torch.tensor([[[[1.0, 0.0], [1.0, 0.0]]], [[[3.0, 0.0], [0.0, 0.0]]]], requires_grad=True)  # [K, N, F, 2]
    logits = torch.tensor([list(logits)], requires_grad=True)
    out = ModeOutput(loc=loc, scale=torch.ones(2, 1, 2, 2), logits=logits)
    return out, torch.zeros(1, 2, 2), torch.ones(1, 2, dtype=torch.bool)


def _cls_aux(out, y, mask, cfg):
    _, parts = pioformer_loss(PioformerOutput(aux=out, main=None, refined_loc=None, refined_logits=None), y, mask, cfg)
    return parts["cls_aux"]


def test_soft_and_wta_targets_by_hand():
    out, y, mask = _one_agent()
    log_z = math.log(1 + math.e)  # logits (1, 0): ln p = (1 - ln(1 + e), -ln(1 + e))
    soft = torch.sigmoid(torch.tensor(0.5)).item()  # softmax(-(1, 1.5) / 1 m)[0]
    assert _cls_aux(out, y, mask, LossConfig()) == pytest.approx(log_z - soft, rel=1e-6)
    sharp = torch.sigmoid(torch.tensor(1.0)).item()  # tau 0.5 m: softmax(-(2, 3))[0]
    assert _cls_aux(out, y, mask, LossConfig(cls_temperature=0.5)) == pytest.approx(log_z - sharp, rel=1e-6)
    assert _cls_aux(out, y, mask, LossConfig(cls_target="wta")) == pytest.approx(log_z, rel=1e-6)  # one-hot on mode 1
    wta = winner_takes_all(out.loc, y, mask, LossConfig(cls_target="wta"))
    assert wta.best.tolist() == [0] and wta.cls_target.tolist() == [[0.0, 1.0]]  # regression winner unchanged
    early = winner_takes_all(out.loc, y, torch.tensor([[True, False]]), LossConfig(cls_target="wta"))
    assert early.cls_target.tolist() == [[1.0, 0.0]]  # FDE at the last valid step (step 0: errors 1 and 3)


def test_mixture_nll_value_and_responsibility_gradient_by_hand():
    out, y, mask = _one_agent(logits=(0.0, 0.0))
    cfg = LossConfig(cls_target="mixture-nll")
    # Endpoint densities: mode 0 at (1, 0): e^-1 / 4; mode 1 on the truth: 1 / 4. p = (1/2, 1/2).
    assert _cls_aux(out, y, mask, cfg) == pytest.approx(3 * math.log(2) - math.log(1 + math.exp(-1)), rel=1e-6)
    term = soft_cross_entropy_sum(out.logits, winner_takes_all(out.loc, y, mask, cfg, out.scale))[0]
    grad_logits, grad_loc = torch.autograd.grad(term, (out.logits, out.loc), allow_unused=True)
    r0 = math.exp(-1) / (1 + math.exp(-1))  # posterior responsibility of mode 0
    assert grad_logits[0].tolist() == pytest.approx([0.5 - r0, r0 - 0.5], rel=1e-5)  # p - r
    assert grad_loc is None  # trajectories (and scales) detached


def test_unknown_target_and_bad_temperature_are_refused():
    with pytest.raises(ConfigError, match="cls_target 'hard' unknown; choose from soft, wta, mixture-nll"):
        LossConfig(cls_target="hard")
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(ConfigError, match="cls_temperature"):
            LossConfig(cls_temperature=bad)


def _batch():
    from predictor.data import collate, scene_tensors
    from predictor.synthetic import synthetic_scene

    return collate([scene_tensors(synthetic_scene(3, seed=2), 50.0)])


def test_prn_offsets_held_at_zero_keep_stage3_losses():
    torch.manual_seed(0)
    model = Pioformer(ModelConfig(variant="no-prn-offsets", **TINY))
    batch = _batch()
    out = model(batch, stage=3, need_aux=True)
    assert model.max_stage == 3 and sum(p.numel() for p in model.refinement.parameters()) == 0
    assert torch.equal(out.refined_loc, out.main.loc) and torch.equal(out.refined_logits, out.main.logits)
    _, parts = pioformer_loss(out, batch.y, batch.y_valid, LossConfig())
    assert {"reg_refine", "cls_refine"} <= set(parts)


def test_plain_pairwise_graph_attends_to_every_neighbour():
    att = NeighbourAttention(4, 2)
    for lin in (att.query, att.key):  # equal scores: each agent averages its neighbours' values
        torch.nn.init.zeros_(lin.weight)
        torch.nn.init.zeros_(lin.bias)
    tau = torch.randn(3, 4)
    incoming = att(tau, src=torch.tensor([1, 2]), dst=torch.tensor([0, 0]))
    assert torch.allclose(incoming[0], att.value(tau[1:]).mean(0)) and torch.count_nonzero(incoming[1:]) == 0
    hi = HyperInteractor(ModelConfig(variant="pairwise-gnn", **TINY))
    hi.incidence = lambda *a: pytest.fail("the pairwise graph must not build hyperedges")
    batch = _batch()
    assert hi(torch.randn(batch.positions.shape[0], 16), torch.randn(batch.positions.shape[0], 16), batch).shape[1] == 16
