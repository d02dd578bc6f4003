"""Typed configuration of Pioformer and its training, with the paper's defaults (Sec. 4, 5.1)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, Mapping, get_args

from predictor.sample import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES

#: Model variants: the full model, the CTN alone (stage 1 / HiVT baseline), the ablations of
#: paper Table 5 (without TPN, without PRN) and Table 6 (pairwise graphs), and two controls:
#: "no-prn-offsets" trains stage 3's losses with the PRN's offsets held at zero (the refined
#: output is the proposals), "gnn" passes pairwise messages among each agent's hyperedge
#: members, "pairwise-gnn" lets each agent attend to every neighbour within `local_radius`
#: (no affinity grouping: the plain pairwise graph).
Variant = Literal["pioformer", "ctn", "no-tpn", "no-prn", "gnn", "no-prn-offsets", "pairwise-gnn"]
VARIANTS: tuple[str, ...] = get_args(Variant)
#: Hyperedge search methods for eq. 10; "auto" = exhaustive up to `exhaustive_max_agents`, greedy above.
HyperedgeSearch = Literal["auto", "exhaustive", "greedy", "topk"]
HYPEREDGE_SEARCHES: tuple[str, ...] = get_args(HyperedgeSearch)
#: How the decoders' location output becomes positions (ModelConfig.trajectory_param).
TrajectoryParam = Literal["position", "displacement", "velocity-residual"]
TRAJECTORY_PARAMS: tuple[str, ...] = get_args(TrajectoryParam)
#: The TPN's interactor: hypergraph (eq. 11-12), pairwise messages among hyperedge members, or
#: attention over every neighbour within the local radius (the plain pairwise graph, paper Table 6).
Interactor = Literal["hgnn", "gnn", "pairwise"]
INTERACTORS: tuple[str, ...] = get_args(Interactor)
#: ModelConfig fields the CTN does not depend on (the variant and the TPN / PRN settings):
#: a stage-1 checkpoint serves every config that agrees on the other fields.
NON_CTN_FIELDS = ("variant", "hyperedge_size", "hyperedge_search", "exhaustive_max_agents",
                  "refine_neighbours", "refine_global_layers", "position_scale")
#: ModelConfig fields the CTN + TPN (stages 1-2) do not depend on: a stage-2 checkpoint serves
#: every config that agrees on the other fields (e.g. the no-PRN control of stage 3).
NON_TPN_FIELDS = ("variant", "refine_neighbours", "refine_global_layers", "position_scale")


@dataclass(frozen=True)
class ModelConfig:
    """Architecture. Defaults: Pioformer-64 (HiVT-64 hyperparameters for the CTN)."""

    variant: Variant = "pioformer"
    embed_dim: int = 64  #: 64 for Pioformer, 128 for Pioformer-L
    num_heads: int = 8
    dropout: float = 0.1
    num_temporal_layers: int = 4
    num_global_layers: int = 3
    local_radius: float = 50.0  #: [m] agent-agent and agent-lane edges
    history_steps: int = HISTORY_STEPS
    future_steps: int = FUTURE_STEPS
    num_modes: int = NUM_MODES
    min_scale: float = 1e-3  #: Laplace scale = ELU + 1 + min_scale (HiVT)
    #: How the decoders' location MLP output becomes positions (TRAJECTORY_PARAMS):
    #: "position": positions directly (HiVT); "displacement": per-step displacements, summed;
    #: "velocity-residual": per-step displacements added to the agent's last observed
    #: displacement, summed (the MLP learns the departure from constant velocity). Both
    #: non-HiVT options are recorded deviations for a training budget of a few thousand steps.
    trajectory_param: TrajectoryParam = "velocity-residual"
    # TPN, Hyper-Interactor (eq. 9-15)
    hyperedge_size: int = 4  #: S, agents per hyperedge
    hyperedge_search: HyperedgeSearch = "auto"
    exhaustive_max_agents: int = 12  #: "auto" searches exhaustively up to this many agents per scene
    # PRN (eq. 17-23)
    refine_neighbours: int = 8  #: the reused GI runs per mode over each agent's nearest neighbours only
    refine_global_layers: int = 1  #: how many of the GI's layers the PRN reuses (shared weights)
    position_scale: float = 10.0  #: [m] positions are divided by this before the bi-GRU

    @property
    def use_tpn(self) -> bool:
        return self.variant in ("pioformer", "no-prn", "gnn", "no-prn-offsets", "pairwise-gnn")

    @property
    def use_prn(self) -> bool:
        """Whether the model has a third stage with the PRN's losses (for "no-prn-offsets" the PRN
        has no weights and its offsets are zero: the refined output is the proposals)."""
        return self.variant in ("pioformer", "no-tpn", "gnn", "no-prn-offsets", "pairwise-gnn")

    @property
    def prn_offsets(self) -> bool:
        """Whether the PRN computes offsets (False: held at zero, the "no-prn-offsets" control)."""
        return self.use_prn and self.variant != "no-prn-offsets"

    @property
    def interactor(self) -> Interactor:
        """"hgnn" (hypergraph, eq. 11-12), "gnn" (messages among hyperedge members) or "pairwise"
        (attention over every neighbour within the local radius, paper Table 6)."""
        return {"gnn": "gnn", "pairwise-gnn": "pairwise"}.get(self.variant, "hgnn")

    def __post_init__(self) -> None:
        check_model_config_ranges(self)
        if self.variant not in VARIANTS:
            raise ConfigError(f"variant {self.variant!r} unknown; choose from {', '.join(VARIANTS)}")
        if self.hyperedge_search not in HYPEREDGE_SEARCHES:
            raise ConfigError(
                f"hyperedge_search {self.hyperedge_search!r} unknown; choose from {', '.join(HYPEREDGE_SEARCHES)}"
            )
        if self.trajectory_param not in TRAJECTORY_PARAMS:
            raise ConfigError(f"trajectory_param must be one of {', '.join(TRAJECTORY_PARAMS)}, got {self.trajectory_param!r}")
        if self.embed_dim % self.num_heads:
            raise ConfigError(f"embed_dim {self.embed_dim} must be divisible by num_heads {self.num_heads}")
        if self.hyperedge_size < 2:
            raise ConfigError(f"hyperedge_size must be >= 2, got {self.hyperedge_size}")
        if not 0 <= self.refine_global_layers <= self.num_global_layers:
            raise ConfigError(
                f"refine_global_layers must be in [0, {self.num_global_layers}], got {self.refine_global_layers}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "ModelConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ConfigError(f"model config has unknown fields {sorted(unknown)}; is it from another version?")
        return cls(**dict(data))

    def with_(self, **changes: Any) -> "ModelConfig":
        return replace(self, **changes)


#: Targets of the classification losses (eq. 25, 29, 32; LossConfig.cls_target):
#: "soft": softmax_k(-ADE_k / cls_temperature), HiVT's; "wta": one-hot of the best mode by FDE;
#: "mixture-nll": QCNet's negative log-likelihood of the endpoint under the mixture, trajectories
#: and scales detached (its gradient pulls the probabilities to the posterior responsibilities).
ClsTarget = Literal["soft", "wta", "mixture-nll"]
CLS_TARGETS: tuple[str, ...] = get_args(ClsTarget)
#: [m] the soft target's temperature by default (HiVT's softmax of -ADE over 1 m).
DEFAULT_CLS_TEMPERATURE = 1.0


@dataclass(frozen=True)
class LossConfig:
    """Loss weights (eq. 27, 33): lambda1 = 1, lambda2 = 5 (paper Sec. 5.1), and the target of the
    classification terms (CLS_TARGETS; the regression winner is the same for every target)."""

    lambda1: float = 1.0
    lambda2: float = 5.0
    cls_target: ClsTarget = "soft"
    cls_temperature: float = DEFAULT_CLS_TEMPERATURE  #: [m] tau of the "soft" target

    def __post_init__(self) -> None:
        if self.cls_target not in CLS_TARGETS:
            raise ConfigError(f"LossConfig.cls_target {self.cls_target!r} unknown; choose from {', '.join(CLS_TARGETS)} "
                              "(pioformer train --cls-target)")
        value = self.cls_temperature
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (math.isfinite(value) and value > 0):
            raise ConfigError(f"LossConfig.cls_temperature is {value!r}; expected a finite number > 0 in metres "
                              "(pioformer train --cls-temperature)")


#: What a training sample is (TrainConfig.sampler): "windows", one scene window with every agent
#: supervised (each window once an epoch); "crops", one crop around each scored agent of a window
#: (predictor/crops.py; a window's agents several times an epoch).
Sampler = Literal["windows", "crops"]
SAMPLERS: tuple[str, ...] = get_args(Sampler)
#: The validation metric that picks a stage's best.pt and that early stopping watches (lower is better).
SelectMetric = Literal["minFDE6", "brier_minFDE6"]
SELECT_METRICS: tuple[str, ...] = get_args(SelectMetric)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (paper Sec. 5.1 and HiVT): AdamW, cosine annealing, batch 32."""

    lr: float = 5e-4
    weight_decay: float = 1e-4
    batch_size: int = 32
    epochs: int = 64
    seed: int = 0
    num_workers: int = 0
    checkpoint_every_steps: int = 0  #: 0 = only at epoch ends
    max_steps: int = 0  #: 0 = no cap; otherwise stop each stage after this many steps
    epoch_samples: int = 0  #: 0 = an epoch is the whole training set; else M samples per epoch
    loss: LossConfig = field(default_factory=LossConfig)
    sampler: Sampler = "windows"  #: SAMPLERS
    select_metric: SelectMetric = "minFDE6"  #: SELECT_METRICS
    #: Stop a stage once `select_metric` has not improved for this many validations (0: never early)...
    patience: int = 0
    #: ...but not before this many optimisation steps.
    min_steps: int = 0

    def __post_init__(self) -> None:
        for name, known, flag in (("sampler", SAMPLERS, "--sampler"), ("select_metric", SELECT_METRICS, "--select-metric")):
            if getattr(self, name) not in known:
                raise ConfigError(f"TrainConfig.{name} {getattr(self, name)!r} unknown; choose from {', '.join(known)} "
                                  f"(pioformer train {flag})")
        for name in ("patience", "min_steps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ConfigError(f"TrainConfig.{name} is {value!r}; expected an int >= 0 "
                                  f"(pioformer train --{name.replace('_', '-')})")


# --------------------------------------------------------------------------- numeric ranges
# (kept in one block at the end of the module, imports included, so it merges cleanly)
import math  # noqa: E402
import numbers  # noqa: E402

from predictor.errors import ConfigError  # noqa: E402

#: Smallest allowed value of each integer ModelConfig field.
MODEL_INT_MINIMUMS = {
    "embed_dim": 2, "num_heads": 1, "num_temporal_layers": 1, "num_global_layers": 1, "num_modes": 1,
    "hyperedge_size": 2, "exhaustive_max_agents": 0, "refine_neighbours": 1, "refine_global_layers": 0,
}
#: ModelConfig fields fixed by the sample format (predictor/sample.py).
MODEL_FIXED_STEPS = {"history_steps": HISTORY_STEPS, "future_steps": FUTURE_STEPS}
#: Float ModelConfig fields: (lowest, highest, whether the lowest value itself is allowed); the highest is excluded.
MODEL_FLOAT_RANGES = {
    "dropout": (0.0, 1.0, True), "local_radius": (0.0, math.inf, False), "min_scale": (0.0, math.inf, False),
    "position_scale": (0.0, math.inf, False),
}


def check_model_config_ranges(cfg: "ModelConfig") -> None:
    """Types and ranges of ModelConfig's numeric fields; ConfigError naming the field, the value found
    and the range expected (before any arithmetic on them, so a 0 never becomes a ZeroDivisionError)."""
    def fail(name: str, expected: str) -> None:
        value = getattr(cfg, name)
        raise ConfigError(f"ModelConfig.{name} is {value!r} ({type(value).__name__}); expected {expected}")

    for name in (*MODEL_INT_MINIMUMS, *MODEL_FIXED_STEPS):
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            fail(name, "an integer")
    for name, lowest in MODEL_INT_MINIMUMS.items():
        if getattr(cfg, name) < lowest:
            fail(name, f"an integer >= {lowest}")
    for name, steps in MODEL_FIXED_STEPS.items():
        if getattr(cfg, name) != steps:
            fail(name, f"{steps} (fixed by the sample format, predictor/sample.py)")
    if cfg.embed_dim % 2 or cfg.embed_dim % cfg.num_heads:
        fail("embed_dim", f"an even multiple of num_heads {cfg.num_heads} (the PRN's bi-GRU halves it)")
    for name, (lowest, highest, closed) in MODEL_FLOAT_RANGES.items():
        value = getattr(cfg, name)
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            fail(name, "a number")
        if not (lowest <= value < highest if closed else lowest < value < highest):
            fail(name, f"a number in {'[' if closed else '('}{lowest}, {highest})")
