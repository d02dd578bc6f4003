"""Building blocks: input embeddings, edge-list graph attention with a gated update, MLPs.

Graph attention works on edge lists (`src`, `dst` index tensors) with a scatter
softmax built from `scatter_reduce` and `index_add_`: cost grows with the number of
edges, never with a dense N x N (x T) mask.
"""
from __future__ import annotations

import torch
from torch import nn

#: Width multiplier of the transformer feed-forward blocks (HiVT: 4).
FEEDFORWARD_RATIO = 4


class SingleInputEmbedding(nn.Module):
    """MLP embedding of one continuous input: 3 linear layers with LayerNorm (HiVT)."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.embed = nn.Sequential(
            nn.Linear(in_channels, out_channels), nn.LayerNorm(out_channels), nn.ReLU(inplace=True),
            nn.Linear(out_channels, out_channels), nn.LayerNorm(out_channels), nn.ReLU(inplace=True),
            nn.Linear(out_channels, out_channels), nn.LayerNorm(out_channels),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.embed(x)


class MultipleInputEmbedding(nn.Module):
    """Sum of per-input MLP embeddings (plus optional categorical embeddings), then an MLP (HiVT)."""

    def __init__(self, in_channels: list[int], out_channels: int) -> None:
        super().__init__()
        self.module_list = nn.ModuleList(
            nn.Sequential(nn.Linear(c, out_channels), nn.LayerNorm(out_channels), nn.ReLU(inplace=True),
                          nn.Linear(out_channels, out_channels))
            for c in in_channels
        )
        self.aggr_embed = nn.Sequential(
            nn.LayerNorm(out_channels), nn.ReLU(inplace=True),
            nn.Linear(out_channels, out_channels), nn.LayerNorm(out_channels),
        )

    def forward(self, inputs: list[torch.Tensor], categorical: list[torch.Tensor] | None = None) -> torch.Tensor:
        out = self.module_list[0](inputs[0])
        for module, x in zip(self.module_list[1:], inputs[1:]):
            out = out + module(x)
        for c in categorical or ():
            out = out + c
        return self.aggr_embed(out)


def feed_forward(dim: int, dropout: float) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(dim, dim * FEEDFORWARD_RATIO), nn.ReLU(inplace=True), nn.Dropout(dropout),
        nn.Linear(dim * FEEDFORWARD_RATIO, dim), nn.Dropout(dropout),
    )


def scatter_softmax(scores: torch.Tensor, index: torch.Tensor, num_nodes: int) -> torch.Tensor:
    """Softmax of `scores` [E, H] over the edges sharing the same `index` [E] (destination node)."""
    expanded = index.unsqueeze(-1).expand_as(scores)
    node_max = scores.new_full((num_nodes, scores.shape[1]), float("-inf"))
    node_max = node_max.scatter_reduce(0, expanded, scores, reduce="amax", include_self=True)
    exp = (scores - node_max.index_select(0, index)).exp()
    denom = scores.new_zeros((num_nodes, scores.shape[1])).index_add_(0, index, exp)
    return exp / denom.index_select(0, index).clamp_min(1e-16)


class GatedGraphAttention(nn.Module):
    """One HiVT-style attention layer over an edge list, pre-LayerNorm, with a gated update.

    Query from the (normed) destination embedding; keys/values from per-edge message
    embeddings `[E, D]` (and optionally from the source node embeddings, for the global
    interactor: key = W_k x_j + W_ke s_ij, eq. 6). Update (HiVT):
    `agg + g * (W_self x_i - agg)`, `g = sigmoid(W_ih agg + W_hh x_i)`, then a 4x feed-forward.
    """

    def __init__(self, dim: int, num_heads: int, dropout: float, node_keys: bool = False) -> None:
        super().__init__()
        self.dim, self.num_heads, self.head_dim = dim, num_heads, dim // num_heads
        self.node_keys = node_keys
        self.lin_q = nn.Linear(dim, dim)
        self.lin_k = nn.Linear(dim, dim)
        self.lin_v = nn.Linear(dim, dim)
        if node_keys:
            self.lin_k_edge = nn.Linear(dim, dim)
            self.lin_v_edge = nn.Linear(dim, dim)
        self.lin_self = nn.Linear(dim, dim)
        self.lin_ih = nn.Linear(dim, dim)
        self.lin_hh = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.attn_drop = nn.Dropout(dropout)
        self.proj_drop = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = feed_forward(dim, dropout)

    def forward(self, x: torch.Tensor, messages: torch.Tensor, src: torch.Tensor, dst: torch.Tensor,
                source_x: torch.Tensor | None = None) -> torch.Tensor:
        """x [Nd, D] destination embeddings; messages [E, D]; src, dst [E]; source_x [Ns, D] or None.

        With `node_keys`, sources are `source_x` (defaults to x) indexed by `src` and the
        edge `messages` are added to keys/values; otherwise the messages are the keys/values.
        """
        x = x + self._attention(self.norm1(x), messages, src, dst, source_x)
        return x + self.mlp(self.norm2(x))

    def _attention(self, x: torch.Tensor, messages: torch.Tensor, src: torch.Tensor, dst: torch.Tensor,
                   source_x: torch.Tensor | None) -> torch.Tensor:
        n, h, d = x.shape[0], self.num_heads, self.head_dim
        if self.node_keys:
            nodes = (x if source_x is None else source_x).index_select(0, src)  # [E, D]
            key = self.lin_k(nodes) + self.lin_k_edge(messages)
            value = self.lin_v(nodes) + self.lin_v_edge(messages)
        else:
            key, value = self.lin_k(messages), self.lin_v(messages)
        query = self.lin_q(x).index_select(0, dst).view(-1, h, d)  # [E, H, d]
        scores = (query * key.view(-1, h, d)).sum(-1) / d ** 0.5  # [E, H]
        alpha = self.attn_drop(scatter_softmax(scores, dst, n))
        agg = x.new_zeros((n, h, d)).index_add_(0, dst, value.view(-1, h, d) * alpha.unsqueeze(-1))
        agg = agg.view(n, self.dim)
        gate = torch.sigmoid(self.lin_ih(agg) + self.lin_hh(x))
        return self.proj_drop(self.out_proj(agg + gate * (self.lin_self(x) - agg)))


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int = 2, norm: bool = True) -> nn.Sequential:
    """`layers` linear layers, LayerNorm + ReLU between them."""
    mods: list[nn.Module] = []
    dim = in_dim
    for _ in range(layers - 1):
        mods += [nn.Linear(dim, hidden)] + ([nn.LayerNorm(hidden)] if norm else []) + [nn.ReLU(inplace=True)]
        dim = hidden
    mods.append(nn.Linear(dim, out_dim))
    return nn.Sequential(*mods)
