"""Training losses (paper Sec. 4.5, eq. 24-33).

Every agent with a target is supervised, masked to its valid future steps. For each
decoder, the best mode k* (the regression winner) is the one with the smallest sum of L2
errors over valid steps (winner takes all, HiVT), whatever the classification target. The
classification terms (eq. 25, 29, 32) take their target from `LossConfig.cls_target`:
  "soft"         pi_k = softmax_k(-ADE_k / tau), tau = `cls_temperature` [m], detached (HiVT: tau 1 m);
  "wta"          the one-hot of the best mode by FDE (at the agent's last valid step);
  "mixture-nll"  -log sum_k p_k Laplace(y_end | mu_k,end, b_k,end) at the last valid step, the
                 locations and scales detached (QCNet): its gradient in the logits is p - r, r_k the
                 posterior responsibility p_k Laplace_k / sum_j p_j Laplace_j, so the
                 responsibilities are its target.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
import torch.nn.functional as F

from predictor.config import LossConfig
from predictor.decoder import ModeOutput
from predictor.pioformer import PioformerOutput


@dataclass
class WinnerTakesAll:
    best: torch.Tensor  #: [M] regression winner per supervised agent (smallest summed L2 error)
    agents: torch.Tensor  #: [M] indices of the supervised agents
    #: [M, K] the classification target distribution ("soft", "wta"); None for "mixture-nll"
    cls_target: torch.Tensor | None
    #: [M, K] detached log-density of each mode at the endpoint ("mixture-nll"), else None
    endpoint_log_density: torch.Tensor | None = None


def last_valid_step(mask: torch.Tensor) -> torch.Tensor:
    """mask [M, F] bool (each row with a valid step) -> [M] long: the index of the last valid step."""
    steps = torch.arange(mask.shape[1], device=mask.device)
    return torch.where(mask, steps, torch.full_like(steps, -1)).amax(1)


def laplace_endpoint_log_density(loc: torch.Tensor, scale: torch.Tensor, y: torch.Tensor, last: torch.Tensor) -> torch.Tensor:
    """log prod_d Laplace(y_d | mu_d, b_d) of each mode at step `last` of each agent.

    loc, scale [K, M, F, 2], y [M, F, 2], last [M] -> [M, K]."""
    rows = torch.arange(y.shape[0], device=y.device)
    mu, b = loc[:, rows, last], scale[:, rows, last]  # [K, M, 2]
    return -(torch.log(2.0 * b) + (y[rows, last] - mu).abs() / b).sum(-1).t()


def winner_takes_all(loc: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, cfg: LossConfig | None = None,
                     scale: torch.Tensor | None = None) -> WinnerTakesAll:
    """loc [K, N, F, 2], y [N, F, 2], mask [N, F] (scale [K, N, F, 2], needed by "mixture-nll")
    -> the regression winners and the classification targets of the agents with targets."""
    cfg = cfg or LossConfig()
    agents = torch.nonzero(mask.any(1)).squeeze(1)
    valid = mask[agents]
    err = (loc[:, agents] - y[agents]).norm(dim=-1) * valid  # [K, M, F]
    l2 = err.sum(-1)  # [K, M]
    best = l2.argmin(0)
    last = last_valid_step(valid)
    if cfg.cls_target == "soft":
        ade = l2 / valid.sum(-1).clamp_min(1)
        return WinnerTakesAll(best, agents, torch.softmax(-ade / cfg.cls_temperature, dim=0).t().detach())
    if cfg.cls_target == "wta":
        fde = err[:, torch.arange(agents.numel(), device=loc.device), last]  # [K, M]
        return WinnerTakesAll(best, agents, F.one_hot(fde.argmin(0), loc.shape[0]).to(loc.dtype).detach())
    if scale is None:
        raise ValueError("the mixture-nll classification target needs the decoder's Laplace scales")
    log_density = laplace_endpoint_log_density(loc[:, agents].detach(), scale[:, agents].detach(), y[agents], last)
    return WinnerTakesAll(best, agents, None, log_density)


#: A loss term before normalisation: (sum over its elements, number of elements).
SumCount = tuple[torch.Tensor, torch.Tensor]
#: Sums a vector of element counts over every training process (identity for one process).
CountReducer = Callable[[torch.Tensor], torch.Tensor]


def _sum_count(values: torch.Tensor, valid: torch.Tensor, anchor: torch.Tensor) -> SumCount:
    """Sum and count of `values[valid]`; an empty selection gives a zero sum that keeps `anchor`'s graph."""
    if valid.any():
        return values[valid].sum(), valid.sum().to(values.dtype)
    zero = anchor.sum() * 0.0
    return zero, zero.detach()


def laplace_nll_sum(out: ModeOutput, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> SumCount:
    """Eq. 24 / 28 before the mean: -log Laplace(y | mu_k*, b_k*) summed over valid steps and both coordinates."""
    m = wta.agents
    loc = out.loc[wta.best, m]  # [M, F, 2]
    scale = out.scale[wta.best, m]
    nll = torch.log(2.0 * scale) + (y[m] - loc).abs() / scale
    return _sum_count(nll, mask[m], loc)


def soft_cross_entropy_sum(logits: torch.Tensor, wta: WinnerTakesAll) -> SumCount:
    """Eq. 25 / 29 / 32 before the mean, summed over supervised agents: the cross-entropy
    -sum_k pi_k log softmax(logits)_k against the target pi ("soft", "wta"), or the mixture's
    endpoint NLL -log sum_k softmax(logits)_k exp(log-density_k) ("mixture-nll")."""
    log_p = F.log_softmax(logits[wta.agents], -1)  # [M, K]
    if wta.cls_target is not None:
        per_agent = -(wta.cls_target * log_p).sum(-1)  # [M]
    else:
        per_agent = -torch.logsumexp(log_p + wta.endpoint_log_density, -1)
    return _sum_count(per_agent, torch.ones_like(per_agent, dtype=torch.bool), logits)


def smooth_l1_displacement_sum(loc: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> SumCount:
    """Eq. 30-31 before the mean: SmoothL1 of the per-step displacement norm ||Y_k* - Y||
    (0.5 d^2 below 1 m, d - 0.5 above), summed over valid steps."""
    m = wta.agents
    d = (loc[wta.best, m] - y[m]).norm(dim=-1)  # [M, F]
    per_step = torch.where(d < 1.0, 0.5 * d ** 2, d - 0.5)
    return _sum_count(per_step, mask[m], loc)


def _mean(term: SumCount) -> torch.Tensor:
    total, count = term
    return total / count.clamp_min(1.0)


def laplace_nll(out: ModeOutput, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 24 / 28: -log Laplace(y | mu_k*, b_k*), mean over valid steps and both coordinates."""
    return _mean(laplace_nll_sum(out, y, mask, wta))


def soft_cross_entropy(logits: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 25 / 29 / 32: -sum_k pi_k log softmax(logits)_k, mean over supervised agents."""
    return _mean(soft_cross_entropy_sum(logits, wta))


def smooth_l1_displacement(loc: torch.Tensor, y: torch.Tensor, mask: torch.Tensor, wta: WinnerTakesAll) -> torch.Tensor:
    """Eq. 30-31: SmoothL1 of the per-step displacement norm, mean over valid steps."""
    return _mean(smooth_l1_displacement_sum(loc, y, mask, wta))


def loss_terms(out: PioformerOutput, y: torch.Tensor, mask: torch.Tensor,
               cfg: LossConfig | None = None) -> dict[str, SumCount]:
    """Every term of the parts that ran (out.main / out.refined_loc not None), before normalisation.
    The refined trajectories have no scales of their own: "mixture-nll" uses the proposals'."""
    terms: dict[str, SumCount] = {}
    if out.aux is not None:
        wta = winner_takes_all(out.aux.loc, y, mask, cfg, out.aux.scale)
        terms["reg_aux"] = laplace_nll_sum(out.aux, y, mask, wta)
        terms["cls_aux"] = soft_cross_entropy_sum(out.aux.logits, wta)
    if out.main is not None:
        wta = winner_takes_all(out.main.loc, y, mask, cfg, out.main.scale)
        terms["reg_base"] = laplace_nll_sum(out.main, y, mask, wta)
        terms["cls_base"] = soft_cross_entropy_sum(out.main.logits, wta)
    if out.refined_loc is not None:
        proposal = out.main if out.main is not None else out.aux
        wta = winner_takes_all(out.refined_loc, y, mask, cfg, None if proposal is None else proposal.scale)
        terms["reg_refine"] = smooth_l1_displacement_sum(out.refined_loc, y, mask, wta)
        terms["cls_refine"] = soft_cross_entropy_sum(out.refined_logits, wta)
    return terms


def _term_weight(name: str, cfg: LossConfig) -> float:
    """1 for the auxiliary terms (L_s1, eq. 26), lambda1 for the main decoder's (eq. 28 + 29),
    lambda2 for the refinement's (eq. 30 + 32)."""
    if name.endswith("_aux"):
        return 1.0
    return cfg.lambda1 if name.endswith("_base") else cfg.lambda2


def pioformer_loss(out: PioformerOutput, y: torch.Tensor, mask: torch.Tensor, cfg: LossConfig,
                   reduce_counts: CountReducer | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """L_s1 (eq. 26), + lambda1 (eq. 28 + 29) = L_s2 (eq. 27), + lambda2 (eq. 30 + 32) = L_s3 (eq. 33).

    Each term is a mean over its elements (valid steps, or supervised agents). With
    `reduce_counts` (data-parallel training) the element counts are summed over every process
    first, so each process's terms are its share of the mean over the *global* batch: summed
    over the processes they equal the single-process loss of the whole batch, whatever the
    split. The logged parts are this process's shares then (the caller sums them).
    """
    terms = loss_terms(out, y, mask, cfg)
    names = list(terms)
    counts = torch.stack([terms[n][1] for n in names]) if names else y.new_zeros(0)
    if reduce_counts is not None:
        counts = reduce_counts(counts)
    parts = {n: terms[n][0] / counts[i].clamp_min(1.0) for i, n in enumerate(names)}
    total = y.new_zeros(())
    for n, value in parts.items():
        total = total + _term_weight(n, cfg) * value
    return total, {k: float(v.detach()) for k, v in parts.items()}
