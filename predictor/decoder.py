"""Laplace-mixture decoder (eq. 7 auxiliary, eq. 16 main): locations mu, scales b and mode
logits for K modes and F future steps, in each agent's local frame."""
from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from predictor.config import ModelConfig


@dataclass
class ModeOutput:
    loc: torch.Tensor  #: [K, N, F, 2] positions relative to the last observed one, local frame
    scale: torch.Tensor  #: [K, N, F, 2] Laplace scales b > 0
    logits: torch.Tensor  #: [N, K] mode logits (probabilities = softmax)


class LaplaceMixtureDecoder(nn.Module):
    """Three MLPs (HiVT): pi from [local, mode], mu and b from an aggregation of [mode, local]."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.embed_dim
        self.future_steps, self.min_scale = cfg.future_steps, cfg.min_scale
        self.param = cfg.trajectory_param
        self.aggr_embed = nn.Sequential(nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True))
        self.loc = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, 2 * cfg.future_steps))
        self.scale = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, 2 * cfg.future_steps))
        self.pi = nn.Sequential(
            nn.Linear(2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
            nn.Linear(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), nn.Linear(d, 1),
        )

    def forward(self, local: torch.Tensor, modes: torch.Tensor, last_step: torch.Tensor | None = None) -> ModeOutput:
        """local [N, D], modes [K, N, D], last_step [N, 2]: last observed displacement per step,
        local frame (used by trajectory_param "velocity-residual")."""
        k, n, _ = modes.shape
        local_k = local.unsqueeze(0).expand(k, -1, -1)
        logits = self.pi(torch.cat((local_k, modes), -1)).squeeze(-1).t()
        out = self.aggr_embed(torch.cat((modes, local_k), -1))
        loc = self.loc(out).view(k, n, self.future_steps, 2)
        if self.param == "velocity-residual":  # config.trajectory_param
            if last_step is None:
                raise ValueError("trajectory_param 'velocity-residual' needs the last observed displacement")
            loc = (loc + last_step[None, :, None, :]).cumsum(2)
        elif self.param == "displacement":
            loc = loc.cumsum(2)
        scale = F.elu(self.scale(out), alpha=1.0).view(k, n, self.future_steps, 2) + 1.0 + self.min_scale
        return ModeOutput(loc=loc, scale=scale, logits=logits)
