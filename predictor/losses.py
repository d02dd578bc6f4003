"""Training losses (paper Sec. 4.5, eq. 24-33 as DESIGN.md numbers them).

Every agent with a target is supervised, masked to its valid future steps. For each
decoder, the best mode k* is the one with the smallest sum of L2 errors over valid steps
(winner takes all, HiVT); the soft target pi_k = softmax_k(-l2_k / valid_steps), detached.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from predictor.config import LossConfig
from predictor.decoder import ModeOutput
from predictor.pioformer import PioformerOutput


@dataclass
class WinnerTakesAll:
    best: torch.Tensor  #: [M] best mode per supervised agent
    soft_target: torch.Tensor  #: [M, K]
    agents: torch.Tensor  #: [M] indices of the supervised agents


def winner_takes_all(loc: torch.Tensor, y: torch.Tensor, mask: torch.Tensor) -> WinnerTakesAll:
    """loc [K, N, F, 2], y [N, F, 2], mask [N, F] -> best modes and soft targets of agents with targets."""
    agents = torch.nonzero(mask.any(1)).squeeze(1)
    err = (loc[:, agents] - y[agents]).norm(dim=-1) * mask[agents]  # [K, M, F]
    l2 = err.sum(-1)  # [K, M]
    steps = mask[agents].sum(-1).clamp_min(1)
    soft = torch.softmax(-l2 / steps, dim=0).t().detach()  # [M, K]
    return WinnerTakesAll(best=l2.argmin(0), soft_target=soft, agents=agents)


def laplace_nll(out: ModeOutput, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 24 / 28: -log Laplace(y | mu_k*, b_k*), mean over valid steps and both coordinates."""
    m = wta.agents
    loc = out.loc[wta.best, m]  # [M, F, 2]
    scale = out.scale[wta.best, m]
    valid = mask[m]
    nll = torch.log(2.0 * scale) + (y[m] - loc).abs() / scale
    return nll[valid].mean() if valid.any() else loc.sum() * 0.0


def soft_cross_entropy(logits: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 25 / 29 / 32: -sum_k pi_k log softmax(logits)_k, mean over supervised agents."""
    if wta.agents.numel() == 0:
        return logits.sum() * 0.0
    return -(wta.soft_target * F.log_softmax(logits[wta.agents], -1)).sum(-1).mean()


def smooth_l1_displacement(loc: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 30-31: SmoothL1 of the per-step displacement norm ||Y_k* - Y|| (0.5 d^2 below 1 m, d - 0.5 above)."""
    m = wta.agents
    d = (loc[wta.best, m] - y[m]).norm(dim=-1)  # [M, F]
    valid = mask[m]
    per_step = torch.where(d < 1.0, 0.5 * d ** 2, d - 0.5)
    return per_step[valid].mean() if valid.any() else loc.sum() * 0.0


def pioformer_loss(out: PioformerOutput, y: torch.Tensor, mask: torch.Tensor, cfg: LossConfig) -> tuple[torch.Tensor, dict[str, float]]:
    """L_s1 (eq. 26), + lambda1 (eq. 28 + 29) = L_s2 (eq. 27), + lambda2 (eq. 30 + 32) = L_s3 (eq. 33).

    The terms present are those of the parts that ran (out.main / out.refined_loc not None).
    """
    parts: dict[str, torch.Tensor] = {}
    total = y.new_zeros(())
    if out.aux is not None:
        wta = winner_takes_all(out.aux.loc, y, mask)
        parts["reg_aux"] = laplace_nll(out.aux, y, mask, wta)
        parts["cls_aux"] = soft_cross_entropy(out.aux.logits, wta)
        total = total + parts["reg_aux"] + parts["cls_aux"]
    if out.main is not None:
        wta = winner_takes_all(out.main.loc, y, mask)
        parts["reg_base"] = laplace_nll(out.main, y, mask, wta)
        parts["cls_base"] = soft_cross_entropy(out.main.logits, wta)
        total = total + cfg.lambda1 * (parts["reg_base"] + parts["cls_base"])
    if out.refined_loc is not None:
        wta = winner_takes_all(out.refined_loc, y, mask)
        parts["reg_refine"] = smooth_l1_displacement(out.refined_loc, y, mask, wta)
        parts["cls_refine"] = soft_cross_entropy(out.refined_logits, wta)
        total = total + cfg.lambda2 * (parts["reg_refine"] + parts["cls_refine"])
    return total, {k: float(v.detach()) for k, v in parts.items()}
