"""TPN Hyper-Interactor (paper Sec. 4.3, eq. 9-15): one hypergraph per scene over the agents'
future-trajectory features tau_i, built from the cosine affinity A (eq. 9) with one hyperedge
of S agents per agent maximising ||A_{Omega,Omega}||_{1,1} (eq. 10); node -> hyperedge
(eq. 11) and hyperedge -> node (eq. 12) MLPs; a low-order MLP branch (eq. 13) mixed in by a
sigmoid gate (eq. 14-15). Two pairwise controls in place of the hypergraph messages: "gnn"
passes messages among each agent's hyperedge members (the affinity grouping kept), "pairwise"
lets each agent attend to every neighbour within the local radius (no affinity grouping, the
plain pairwise graph of paper Table 6); both keep the low-order branch and the gate."""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from predictor.config import ModelConfig
from predictor.data import SceneBatch
from predictor.layers import mlp, scatter_softmax


def radius_neighbours(batch: SceneBatch, history_steps: int, radius: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Directed edges (src j, dst i), j != i, of the agents observed at the last history step
    within `radius` of each other there: ([E] long, [E] long), from the Global Interactor's pairs."""
    last = batch.positions[:, history_steps - 1]
    dist = (last.index_select(0, batch.gi_src) - last.index_select(0, batch.gi_dst)).norm(dim=-1)
    keep = dist <= radius
    return batch.gi_src[keep], batch.gi_dst[keep]


class NeighbourAttention(nn.Module):
    """Multi-head dot-product attention of each agent over its neighbours' features: query from
    tau_i, key and value from tau_j; an agent without neighbours receives zeros. [N, D] -> [N, D]."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        self.num_heads, self.head_dim = num_heads, dim // num_heads
        self.query, self.key, self.value = nn.Linear(dim, dim), nn.Linear(dim, dim), nn.Linear(dim, dim)

    def forward(self, tau: torch.Tensor, src: torch.Tensor, dst: torch.Tensor) -> torch.Tensor:
        e, h, dh = src.numel(), self.num_heads, self.head_dim
        q = self.query(tau).index_select(0, dst).view(e, h, dh)
        k = self.key(tau).index_select(0, src).view(e, h, dh)
        v = self.value(tau).index_select(0, src).view(e, h, dh)
        alpha = scatter_softmax((q * k).sum(-1) / dh ** 0.5, dst, tau.shape[0])  # [E, H]
        return tau.new_zeros(tau.shape).index_add_(0, dst, (alpha.unsqueeze(-1) * v).reshape(e, h * dh))


def cosine_affinity(tau: torch.Tensor) -> torch.Tensor:
    """Eq. 9: A_ij = tau_i . tau_j / (|tau_i| |tau_j|); tau [M, D] -> [M, M]."""
    unit = F.normalize(tau, dim=-1)
    return unit @ unit.t()


def subset_score(abs_a: torch.Tensor, members: torch.Tensor) -> torch.Tensor:
    """||A_{Omega,Omega}||_{1,1} for each row of members [R, S] -> [R]."""
    return abs_a[members.unsqueeze(-1), members.unsqueeze(-2)].sum((-1, -2))


def exhaustive_hyperedges(abs_a: torch.Tensor, size: int) -> torch.Tensor:
    """Eq. 10 solved exactly: for each agent i, the S-subset containing i with the largest
    entrywise |A| sum. abs_a [M, M] -> members [M, S] (row i starts with i). Cost C(M, S)."""
    m = abs_a.shape[0]
    if m <= size:
        return _all_agents(m, abs_a.device)
    combos = torch.combinations(torch.arange(m, device=abs_a.device), size)  # [C, S]
    scores = subset_score(abs_a, combos)  # [C]
    contains = torch.zeros(combos.shape[0], m, dtype=torch.bool, device=abs_a.device)
    contains.scatter_(1, combos, True)
    best = torch.where(contains, scores.unsqueeze(1), torch.full_like(scores, float("-inf")).unsqueeze(1)).argmax(0)
    return _self_first(combos[best])


def greedy_hyperedges(abs_a: torch.Tensor, size: int) -> torch.Tensor:
    """Eq. 10 approximately: start from {i}, add S-1 times the agent that raises the subset sum
    most (gain of j = 2 sum_{k in Omega} |A_jk| + |A_jj|). abs_a [M, M] -> members [M, S]."""
    m = abs_a.shape[0]
    if m <= size:
        return _all_agents(m, abs_a.device)
    rows = torch.arange(m, device=abs_a.device)
    member = torch.eye(m, dtype=torch.bool, device=abs_a.device)
    chosen = [rows]
    diag = abs_a.diagonal()
    for _ in range(size - 1):
        gain = 2.0 * (member.to(abs_a.dtype) @ abs_a) + diag  # [M, M]: row i, candidate j
        gain = gain.masked_fill(member, float("-inf"))
        pick = gain.argmax(1)
        member[rows, pick] = True
        chosen.append(pick)
    return torch.stack(chosen, 1)


def topk_hyperedges(abs_a: torch.Tensor, size: int) -> torch.Tensor:
    """GroupNet's rule: i and its S-1 most similar agents by |A_ij|. abs_a [M, M] -> [M, S]."""
    m = abs_a.shape[0]
    if m <= size:
        return _all_agents(m, abs_a.device)
    rows = torch.arange(m, device=abs_a.device)
    others = abs_a.masked_fill(torch.eye(m, dtype=torch.bool, device=abs_a.device), float("-inf"))
    return torch.cat((rows.unsqueeze(1), others.topk(size - 1, dim=1).indices), 1)


def _all_agents(m: int, device: torch.device) -> torch.Tensor:
    """Scenes of at most S agents: every agent's hyperedge is the whole scene, self first."""
    rows = torch.arange(m, device=device)
    return (rows.unsqueeze(1) + rows.unsqueeze(0)) % max(m, 1)


def _self_first(members: torch.Tensor) -> torch.Tensor:
    """Reorder each row [M, S] so that agent i comes first (row i contains i)."""
    m = members.shape[0]
    rows = torch.arange(m, device=members.device).unsqueeze(1)
    is_self = members == rows
    order = torch.argsort((~is_self).to(torch.int8), dim=1, stable=True)
    return members.gather(1, order)


def search_hyperedges(abs_a: torch.Tensor, size: int, method: str, exhaustive_max_agents: int) -> torch.Tensor:
    if method == "exhaustive" or (method == "auto" and abs_a.shape[0] <= exhaustive_max_agents):
        return exhaustive_hyperedges(abs_a, size)
    if method in ("greedy", "auto"):
        return greedy_hyperedges(abs_a, size)
    if method == "topk":
        return topk_hyperedges(abs_a, size)
    raise ValueError(f"hyperedge search {method!r} unknown; choose exhaustive, greedy, topk or auto")


class HyperInteractor(nn.Module):
    """psi_hyper [N, D] from psi_local [N, D] and the global features [N, D]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.cfg = cfg
        self.history_steps = cfg.history_steps
        self.fuse = mlp(2 * d, d, d)  # tau_i: fusion of the CTN embeddings into a future-trajectory feature
        if cfg.interactor == "pairwise":  # attention over the radius neighbours instead of eq. 11
            self.neighbour_attention = NeighbourAttention(d, cfg.num_heads)
        else:
            self.phi_hyperedge = mlp(d, d, d)  # eq. 11 (GNN variant: the per-neighbour message MLP)
        self.phi_node = mlp(2 * d, d, d)  # eq. 12
        self.phi_s = mlp(d, d, d)  # eq. 13, low-order residual branch
        self.phi_weight = nn.Linear(d, d)  # eq. 14, gate

    def incidence(self, tau: torch.Tensor, batch: SceneBatch) -> tuple[torch.Tensor, torch.Tensor]:
        """Hypergraph of the batch as (member node, hyperedge id) lists; hyperedge id = owning agent.

        One hypergraph per scene over the agents observed at the last history step; other
        agents get the singleton hyperedge {i}.
        """
        present = batch.valid[:, self.history_steps - 1]
        nodes, edges = [], []
        with torch.no_grad():
            for b in range(batch.num_scenes):
                idx = torch.nonzero(present & (batch.scene == b)).squeeze(1)
                if idx.numel() == 0:
                    continue
                abs_a = cosine_affinity(tau.index_select(0, idx)).abs()
                members = search_hyperedges(abs_a, self.cfg.hyperedge_size, self.cfg.hyperedge_search,
                                            self.cfg.exhaustive_max_agents)  # [M, S] local indices
                nodes.append(idx[members].reshape(-1))
                edges.append(idx.unsqueeze(1).expand_as(members).reshape(-1))
            absent = torch.nonzero(~present).squeeze(1)
            nodes.append(absent)
            edges.append(absent)
        return torch.cat(nodes), torch.cat(edges)

    def forward(self, local: torch.Tensor, global_feat: torch.Tensor, batch: SceneBatch) -> torch.Tensor:
        tau = self.fuse(torch.cat((local, global_feat), -1))  # [N, D]
        if self.cfg.interactor == "pairwise":  # every neighbour within the radius, no hypergraph
            src, dst = radius_neighbours(batch, self.history_steps, self.cfg.local_radius)
            incoming = self.neighbour_attention(tau, src, dst)
            return self._combine(tau, incoming)
        node, edge = self.incidence(tau, batch)
        if self.cfg.interactor == "hgnn":
            summed = tau.new_zeros(tau.shape).index_add_(0, edge, tau.index_select(0, node))
            hyperedge = self.phi_hyperedge(summed)  # e_i, eq. 11
            incoming = tau.new_zeros(tau.shape).index_add_(0, node, hyperedge.index_select(0, edge))  # sum_{e_j ∋ i}
        else:  # pairwise GNN: messages from each agent's hyperedge members j != i to i
            pair = node != edge
            src, dst = node[pair], edge[pair]
            incoming = tau.new_zeros(tau.shape).index_add_(0, dst, self.phi_hyperedge(tau).index_select(0, src))
        return self._combine(tau, incoming)

    def _combine(self, tau: torch.Tensor, incoming: torch.Tensor) -> torch.Tensor:
        """Eq. 12-15 from tau [N, D] and the messages each agent received [N, D]."""
        r_high = self.phi_node(torch.cat((tau, incoming), -1))  # eq. 12
        r_low = self.phi_s(tau)  # eq. 13
        omega = torch.sigmoid(self.phi_weight(tau))  # eq. 14
        return r_high * omega + r_low * (1.0 - omega)  # eq. 15
