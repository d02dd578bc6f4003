"""Global Interactor (paper Sec. 4.2, eq. 6): attention among agents' local embeddings
over edges with s_ij = phi_rel([R_i^T (p_j - p_i), cos dtheta_ij, sin dtheta_ij]), then
the projection to K mode embeddings psi_global [K, N, D]."""
from __future__ import annotations

import torch
from torch import nn

from predictor.config import ModelConfig
from predictor.data import SceneBatch
from predictor.geometry import rotate
from predictor.layers import GatedGraphAttention, MultipleInputEmbedding


class GlobalInteractor(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.num_modes, self.history_steps = cfg.num_modes, cfg.history_steps
        self.rel_embed = MultipleInputEmbedding([2, 2], d)  # phi_rel, eq. 6
        self.layers = nn.ModuleList(
            GatedGraphAttention(d, cfg.num_heads, cfg.dropout, node_keys=True) for _ in range(cfg.num_global_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.multihead_proj = nn.Linear(d, cfg.num_modes * d)

    def edge_embeddings(self, batch: SceneBatch, src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
        """s_ij [E, D] (eq. 6) for edges src j -> dst i, in the destination agent's frame."""
        last = batch.positions[:, self.history_steps - 1]
        rel = rotate(last.index_select(0, src) - last.index_select(0, dst), batch.rot.index_select(0, dst))
        dtheta = batch.theta.index_select(0, src) - batch.theta.index_select(0, dst)
        return self.rel_embed([rel, torch.stack((dtheta.cos(), dtheta.sin()), -1)])

    def interact(self, x: torch.Tensor, edge_embed: torch.Tensor, src: torch.Tensor, dst: torch.Tensor,
                 num_layers: int | None = None) -> torch.Tensor:
        """The attention layers (the first `num_layers` of them) over any edge list; x [M, D]."""
        for layer in self.layers[: len(self.layers) if num_layers is None else num_layers]:
            x = layer(x, edge_embed, src, dst)
        return x

    def forward(self, local: torch.Tensor, batch: SceneBatch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """local [N, D] -> (features before the mode projection [N, D], psi_global [K, N, D], s_ij [E_gi, D])."""
        edge_embed = self.edge_embeddings(batch, batch.gi_src, batch.gi_dst)
        x = self.norm(self.interact(local, edge_embed, batch.gi_src, batch.gi_dst))
        modes = self.multihead_proj(x).view(x.shape[0], self.num_modes, -1).transpose(0, 1)
        return x, modes, edge_embed
