"""PRN, Proposal Refinement Network (paper Sec. 4.4, eq. 17-23).

eta (eq. 17): a bi-GRU over [observed positions, proposal positions] of each mode, both
in the agent's local frame and both as positions relative to the last observed one (one
frame, one representation), with a validity flag. Each GRU token holds GRU_CHUNK_STEPS
consecutive steps (0.5 s: 4 history + 6 future tokens), so the recurrence runs 10 steps
instead of 50 over K x N sequences: every position is still seen, at a fifth of the
sequential cost (a recorded design choice; the paper does not say how it feeds the GRU).
The two directions' final states (D/2 each) are concatenated. Consistency MLP (eq. 18); the reused
Global Interactor (eq. 19) and offset heads (eq. 20-21); refined outputs (eq. 22-23).

Cost design of eq. 19: the GI layers (shared weights) run over the K modes at once, but
each agent attends only to its `refine_neighbours` nearest agents of the GI graph, with
the edge embeddings s_ij reused from the CTN's GI pass (same geometry at T_obs), and only
`refine_global_layers` of its layers are re-run. So the cost is K x N x neighbours edges
per layer, linear in N, instead of K x N^2 x 3 layers.

Deviation from the paper, eq. 23: the confidence offsets are added to the base *logits*
and then softmaxed, so the refined confidences stay a distribution.

Control "no-prn-offsets" (`ModelConfig.prn_offsets` False): the PRN has no weights and its
offsets are zero, so the refined output is the proposals and stage 3 trains its own losses
(eq. 30 + 32) on them: against the full stage 3 this isolates what the PRN's offsets and its
pathway into the CTN and TPN add, the losses being the same.
"""
from __future__ import annotations

import torch
from torch import nn

from predictor.config import ModelConfig
from predictor.data import SceneBatch
from predictor.decoder import ModeOutput
from predictor.geometry import rotate
from predictor.global_interactor import GlobalInteractor
from predictor.layers import mlp

#: Steps per bi-GRU token (must divide both the history and the future length).
GRU_CHUNK_STEPS = 5
#: Values per step in a GRU token: x, y, valid flag.
STEP_FEATURES = 3
#: Inputs of the refinement heads: psi_local, psi_global, psi_hyper, psi_consist, psi_post-int.
NUM_HEAD_INPUTS = 5


def nearest_edges(src: torch.Tensor, dst: torch.Tensor, dist: torch.Tensor, num_nodes: int, k: int) -> torch.Tensor:
    """Indices of the edges that keep, for each destination, its k closest sources. [E'] long."""
    if src.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=src.device)
    by_dist = torch.argsort(dist)
    order = by_dist[torch.argsort(dst[by_dist], stable=True)]  # grouped by dst, nearest first
    dst_sorted = dst[order]
    counts = torch.bincount(dst_sorted, minlength=num_nodes)
    starts = torch.cumsum(counts, 0) - counts
    rank = torch.arange(order.numel(), device=src.device) - starts[dst_sorted]
    return order[rank < k]


class ProposalRefinementNetwork(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.cfg = cfg
        if not cfg.prn_offsets:
            return  # offsets held at zero: nothing to learn
        if cfg.history_steps % GRU_CHUNK_STEPS or cfg.future_steps % GRU_CHUNK_STEPS or d % 2:
            raise ValueError(f"history/future steps must be multiples of {GRU_CHUNK_STEPS} and embed_dim even")
        self.encoder = nn.GRU(STEP_FEATURES * GRU_CHUNK_STEPS, d // 2, batch_first=True, bidirectional=True)  # eq. 17
        self.eta_proj = nn.Linear(d, d)  # both directions' final states -> eta
        self.phi_consist = mlp(d, d, d, layers=3)  # eq. 18
        self.phi_refine_traj = mlp(NUM_HEAD_INPUTS * d, d, 2 * cfg.future_steps, layers=3)  # eq. 20
        self.phi_refine_conf = mlp(NUM_HEAD_INPUTS * d, d, 1, layers=3)  # eq. 21

    def forward(self, batch: SceneBatch, local: torch.Tensor, global_modes: torch.Tensor, hyper_modes: torch.Tensor,
                proposal: ModeOutput, gi: GlobalInteractor, gi_edge_embed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """-> refined loc [K, N, F, 2] (eq. 22) and refined logits [N, K] (eq. 23, on logits)."""
        cfg = self.cfg
        if not cfg.prn_offsets:
            return proposal.loc, proposal.logits  # eq. 22-23 with zero offsets
        h = cfg.history_steps
        k, n = global_modes.shape[:2]
        # History as positions relative to the last observed one, local frame: [N, H, 2].
        hist = rotate(batch.positions[:, :h] - batch.positions[:, h - 1:h], batch.rot)
        hist_valid = batch.valid[:, :h].unsqueeze(-1).to(hist.dtype)
        hist = torch.cat((hist * hist_valid / cfg.position_scale, hist_valid), -1)  # [N, H, 3]
        fut = proposal.loc / cfg.position_scale  # [K, N, F, 2]
        fut = torch.cat((fut, torch.ones_like(fut[..., :1])), -1)
        steps = h + cfg.future_steps
        seq = torch.cat((hist.unsqueeze(0).expand(k, -1, -1, -1), fut), 2)  # [K, N, H+F, 3]
        seq = seq.reshape(k * n, steps // GRU_CHUNK_STEPS, GRU_CHUNK_STEPS * STEP_FEATURES)
        _, h_n = self.encoder(seq)  # h_n [2, K*N, D/2]
        eta = self.eta_proj(torch.cat((h_n[0], h_n[1]), -1))  # [K*N, D]
        consist = self.phi_consist(eta)  # eq. 18

        # Eq. 19: the reused GI over each mode's sparse neighbour graph (edge embeddings reused).
        last = batch.positions[:, h - 1]
        dist = (last.index_select(0, batch.gi_src) - last.index_select(0, batch.gi_dst)).norm(dim=-1)
        keep = nearest_edges(batch.gi_src, batch.gi_dst, dist, n, cfg.refine_neighbours)
        src, dst, emb = batch.gi_src[keep], batch.gi_dst[keep], gi_edge_embed[keep]
        offsets = (torch.arange(k, device=src.device) * n).repeat_interleave(src.numel())
        post = gi.interact(eta, emb.repeat(k, 1), src.repeat(k) + offsets, dst.repeat(k) + offsets,
                           num_layers=cfg.refine_global_layers)

        d = local.shape[-1]
        heads_in = torch.cat((local.unsqueeze(0).expand(k, -1, -1), global_modes, hyper_modes,
                              consist.view(k, n, d), post.view(k, n, d)), -1)  # [K, N, 5D]
        delta_y = self.phi_refine_traj(heads_in).view(k, n, cfg.future_steps, 2)  # eq. 20
        delta_pi = self.phi_refine_conf(heads_in).squeeze(-1).t()  # eq. 21, [N, K]
        return proposal.loc + delta_y, proposal.logits + delta_pi  # eq. 22, 23 (logits)
