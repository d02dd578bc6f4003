"""The assembled Pioformer (paper Sec. 4): CTN (local encoder, global interactor, auxiliary
decoder), TPN (Hyper-Interactor + main decoder), PRN, and which parts each training stage runs."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from predictor.config import ModelConfig
from predictor.data import SceneBatch
from predictor.decoder import LaplaceMixtureDecoder, ModeOutput
from predictor.geometry import rotate
from predictor.global_interactor import GlobalInteractor
from predictor.hyper_interactor import HyperInteractor
from predictor.local_encoder import LocalEncoder
from predictor.refinement import ProposalRefinementNetwork

#: Parameter groups per paper part, by attribute name.
CTN_PARTS = ("local_encoder", "global_interactor", "aux_decoder")
TPN_PARTS = ("hyper_interactor", "hyper_proj", "main_decoder")
PRN_PARTS = ("refinement",)


@dataclass
class PioformerOutput:
    aux: ModeOutput | None  #: auxiliary decoder (eq. 7), None at inference when unused
    main: ModeOutput | None  #: main decoder proposals (eq. 16), None without TPN / in stage 1
    refined_loc: torch.Tensor | None  #: [K, N, F, 2] PRN output (eq. 22)
    refined_logits: torch.Tensor | None  #: [N, K] (eq. 23 on logits)

    def final(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(loc [K, N, F, 2], logits [N, K], scale [K, N, F, 2]) of the last stage that ran.

        The refined trajectories have no scale of their own: the proposals' Laplace scales
        are reported with them.
        """
        base = self.main if self.main is not None else self.aux
        assert base is not None
        if self.refined_loc is not None:
            return self.refined_loc, self.refined_logits, base.scale
        return base.loc, base.logits, base.scale


class Pioformer(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.local_encoder = LocalEncoder(cfg)
        self.global_interactor = GlobalInteractor(cfg)
        self.aux_decoder = LaplaceMixtureDecoder(cfg)
        if cfg.use_tpn:
            self.hyper_interactor = HyperInteractor(cfg)
            self.hyper_proj = nn.Linear(cfg.embed_dim, cfg.embed_dim)  # psi_hyper into the K mode embeddings
            self.main_decoder = LaplaceMixtureDecoder(cfg)
        if cfg.use_prn:
            self.refinement = ProposalRefinementNetwork(cfg)

    @property
    def max_stage(self) -> int:
        return 3 if self.cfg.use_prn else 2 if self.cfg.use_tpn else 1

    def stage_parts(self, stage: int) -> tuple[str, ...]:
        parts = CTN_PARTS
        if stage >= 2 and self.cfg.use_tpn:
            parts += TPN_PARTS
        if stage >= 3 and self.cfg.use_prn:
            parts += PRN_PARTS
        return parts

    def init_tpn_as_ctn(self) -> None:
        """Stage 2 start (Sec. 4.5): the TPN begins as the identity on stage 1's output.

        The main decoder is a copy of the auxiliary decoder and `hyper_proj` starts at zero, so
        hyper_modes = global_modes + 0 and the first stage-2 forward returns exactly the stage-1
        (auxiliary) trajectories and probabilities (eq. 16 = eq. 7). The zero projection still
        receives a gradient (dL/dW = dL/d(hyper_modes) psi_hyper^T), so the Hyper-Interactor
        starts learning from the second step on, adding to stage 1's output instead of first
        undoing a random perturbation of it.
        """
        if not self.cfg.use_tpn:
            raise ValueError(f"variant {self.cfg.variant!r} has no TPN to initialise")
        self.main_decoder.load_state_dict(self.aux_decoder.state_dict())
        nn.init.zeros_(self.hyper_proj.weight)
        nn.init.zeros_(self.hyper_proj.bias)

    def forward(self, batch: SceneBatch, stage: int | None = None, need_aux: bool | None = None) -> PioformerOutput:
        """Run the parts of `stage` (default: all the variant has). `need_aux` (default: training)
        computes the auxiliary decoder even when a later stage makes the prediction."""
        stage = self.max_stage if stage is None else min(stage, self.max_stage)
        if stage < 1:
            raise ValueError(f"stage must be 1, 2 or 3, got {stage}")
        need_aux = self.training if need_aux is None else need_aux
        local = self.local_encoder(batch)  # psi_local [N, D]
        global_feat, global_modes, gi_edges = self.global_interactor(local, batch)  # [N, D], [K, N, D]
        uses_aux_as_proposal = stage >= 3 and not self.cfg.use_tpn
        last_step = rotate(batch.last_step, batch.rot)  # [N, 2] local frame
        aux = self.aux_decoder(local, global_modes, last_step) if (need_aux or stage == 1 or uses_aux_as_proposal) else None
        main, hyper_modes = None, global_modes
        if stage >= 2 and self.cfg.use_tpn:
            psi_hyper = self.hyper_interactor(local, global_feat, batch)  # eq. 15
            hyper_modes = global_modes + self.hyper_proj(psi_hyper).unsqueeze(0)
            main = self.main_decoder(local, hyper_modes, last_step)  # eq. 16
        refined_loc = refined_logits = None
        if stage >= 3 and self.cfg.use_prn:
            proposal = main if main is not None else aux
            refined_loc, refined_logits = self.refinement(
                batch, local, global_modes, hyper_modes, proposal, self.global_interactor, gi_edges)
        return PioformerOutput(aux=aux, main=main, refined_loc=refined_loc, refined_logits=refined_logits)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def part_counts(model: Pioformer) -> dict[str, int]:
    """Parameters per named part (the CTN split as HiVT's modules)."""
    enc = model.local_encoder
    counts = {
        "agent_agent": count_parameters(enc.agent_agent),
        "temporal": count_parameters(enc.temporal),
        "agent_lane": count_parameters(enc.agent_lane),
        "global_interactor": count_parameters(model.global_interactor),
        "aux_decoder": count_parameters(model.aux_decoder),
    }
    if model.cfg.use_tpn:
        counts["hyper_interactor"] = count_parameters(model.hyper_interactor) + count_parameters(model.hyper_proj)
        counts["main_decoder"] = count_parameters(model.main_decoder)
    if model.cfg.use_prn:
        counts["refinement"] = count_parameters(model.refinement)
    return counts


def stage_totals(model: Pioformer) -> dict[int, int]:
    """Parameters trained in each stage of the three-stage scheme."""
    return {s: sum(count_parameters(getattr(model, p)) for p in model.stage_parts(s))
            for s in range(1, model.max_stage + 1)}
