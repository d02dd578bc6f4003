"""CTN scene encoder (paper Sec. 4.2, HiVT): agent-agent attention per history step
(eq. 3-4), a temporal transformer, and agent-lane attention (eq. 5) -> psi_local [N, D]."""
from __future__ import annotations

import torch
from torch import nn

from predictor.config import ModelConfig
from predictor.data import LANE_CATEGORICAL, SceneBatch
from predictor.geometry import rotate
from predictor.layers import FEEDFORWARD_RATIO, GatedGraphAttention, MultipleInputEmbedding, SingleInputEmbedding
from predictor.sample import LANE_ATTR_CARDINALITY


class AgentAgentEncoder(nn.Module):
    """Eq. 3-4: z_i^t from the rotated own displacement; z_ij^t from the neighbour's rotated
    displacement and relative position, both in the centre agent's frame; one gated
    cross-attention layer over the per-step edge list. Out [N, H, D]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.center_embed = SingleInputEmbedding(2, d)  # phi_center, eq. 3
        self.nbr_embed = MultipleInputEmbedding([2, 2], d)  # phi_nbr, eq. 4
        self.attention = GatedGraphAttention(d, cfg.num_heads, cfg.dropout)
        self.bos_token = nn.Parameter(torch.zeros(cfg.history_steps, d))
        nn.init.normal_(self.bos_token, std=0.02)

    def forward(self, batch: SceneBatch) -> torch.Tensor:
        n, h = batch.bos.shape
        rot = batch.rot
        center = self.center_embed(rotate(batch.disp, rot).reshape(n * h, 2))
        center = torch.where(batch.bos.reshape(n * h, 1), self.bos_token.repeat(n, 1), center)
        src, dst = batch.aa_src, batch.aa_dst
        rot_e = rot.index_select(0, dst // h)  # [E, 2, 2] centre agent's frame
        disp_flat = batch.disp.reshape(n * h, 2)
        pos_flat = batch.positions[:, :h].reshape(n * h, 2)
        nbr_disp = rotate(disp_flat.index_select(0, src), rot_e)
        rel_pos = rotate(pos_flat.index_select(0, src) - pos_flat.index_select(0, dst), rot_e)
        messages = self.nbr_embed([nbr_disp, rel_pos])
        return self.attention(center, messages, src, dst).view(n, h, -1)


class TemporalEncoder(nn.Module):
    """Transformer over each agent's H step embeddings: padding token at invalid steps, a
    class token appended, learned positions, causal mask, pre-LN layers. Out [N, D]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d, h = cfg.embed_dim, cfg.history_steps
        self.layers = nn.ModuleList(
            nn.TransformerEncoderLayer(d, cfg.num_heads, d * FEEDFORWARD_RATIO, cfg.dropout,
                                       batch_first=True, norm_first=True)
            for _ in range(cfg.num_temporal_layers)
        )
        self.norm = nn.LayerNorm(d)
        self.padding_token = nn.Parameter(torch.zeros(h, d))
        self.cls_token = nn.Parameter(torch.zeros(1, d))
        self.pos_embed = nn.Parameter(torch.zeros(h + 1, d))
        for p in (self.padding_token, self.cls_token, self.pos_embed):
            nn.init.normal_(p, std=0.02)
        self.register_buffer("causal_mask", torch.triu(torch.full((h + 1, h + 1), float("-inf")), 1), persistent=False)

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """x [N, H, D], valid [N, H] -> [N, D]."""
        x = torch.where(valid.unsqueeze(-1), x, self.padding_token.unsqueeze(0))
        x = torch.cat((x, self.cls_token.expand(x.shape[0], 1, -1)), 1) + self.pos_embed
        for layer in self.layers:
            x = layer(x, src_mask=self.causal_mask)
        return self.norm(x[:, -1])


class AgentLaneEncoder(nn.Module):
    """Eq. 5: z_il from the rotated lane vector (with its speed limit), the rotated
    lane-to-agent vector and summed embeddings of the categorical lane attributes; one
    gated cross-attention layer from lanes to agents. Out [N, D]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.lane_embed = MultipleInputEmbedding([3, 2], d)  # phi_lane: [R^T lane vec, speed], R^T (p_l - p_i)
        self.attribute_embeds = nn.ParameterList(
            nn.Parameter(torch.randn(LANE_ATTR_CARDINALITY[name], d) * 0.02) for name in LANE_CATEGORICAL
        )
        self.attention = GatedGraphAttention(d, cfg.num_heads, cfg.dropout)

    def forward(self, x: torch.Tensor, batch: SceneBatch, last_step: int) -> torch.Tensor:
        lane, agent = batch.al_lane, batch.al_agent
        rot_e = batch.rot.index_select(0, agent)
        lane_vec = rotate(batch.lane_vec.index_select(0, lane), rot_e)
        rel = rotate(batch.lane_start.index_select(0, lane) - batch.positions[:, last_step].index_select(0, agent), rot_e)
        cats = batch.lane_cat.index_select(0, lane)
        categorical = [table.index_select(0, cats[:, k]) for k, table in enumerate(self.attribute_embeds)]
        messages = self.lane_embed([torch.cat((lane_vec, batch.lane_speed.index_select(0, lane)), -1), rel], categorical)
        return self.attention(x, messages, lane, agent)


class LocalEncoder(nn.Module):
    """psi_local [N, D] = agent-lane(temporal(agent-agent(scene)))."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.history_steps = cfg.history_steps
        self.agent_agent = AgentAgentEncoder(cfg)
        self.temporal = TemporalEncoder(cfg)
        self.agent_lane = AgentLaneEncoder(cfg)

    def forward(self, batch: SceneBatch) -> torch.Tensor:
        h = self.history_steps
        x = self.agent_agent(batch)
        x = self.temporal(x, batch.valid[:, :h])
        return self.agent_lane(x, batch, h - 1)
