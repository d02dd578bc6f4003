"""`pioformer model-info`: parameter counts per part and per training stage, beside the paper's."""
from __future__ import annotations

import argparse
import json

from cli_values import int_at_least
from predictor.config import VARIANTS, ModelConfig
from predictor.pioformer import Pioformer, part_counts, stage_totals

#: Paper Table 7 (stages 1/2/3 at dim 64) and HiVT-64 as built from HiVT's own modules (counted once).
PAPER_STAGE_PARAMS = {1: 654_000, 2: 733_000, 3: 829_000}
HIVT64_PARAMS = {"agent_agent": 86_016, "temporal": 202_752, "agent_lane": 76_288, "global_interactor": 250_816,
                 "aux_decoder": 37_497, "total": 653_369}
#: The CTN must land within this fraction of HiVT-64.
CTN_TOLERANCE = 0.05


def model_info(dim: int, variant: str) -> dict:
    model = Pioformer(ModelConfig(embed_dim=dim, variant=variant))
    parts = part_counts(model)
    stages = stage_totals(model)
    info = {"dim": dim, "variant": variant, "parts": parts, "stages": stages}
    if dim == 64:
        info["paper_stages"] = {s: PAPER_STAGE_PARAMS[s] for s in stages}
        info["hivt64"] = HIVT64_PARAMS
        info["ctn_vs_hivt64"] = stages[1] / HIVT64_PARAMS["total"] - 1.0
    return info


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dim", type=int_at_least(1), default=64, help="embedding dim (64 Pioformer, 128 Pioformer-L)")
    parser.add_argument("--variant", default="pioformer", choices=VARIANTS)
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def main(args: argparse.Namespace) -> int:
    info = model_info(args.dim, args.variant)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"Pioformer variant {args.variant}, dim {args.dim}")
    print(f"{'part':<20}{'params':>10}{'HiVT-64':>10}")
    for name, n in info["parts"].items():
        ref = info.get("hivt64", {}).get(name)
        print(f"{name:<20}{n:>10,}{(f'{ref:,}' if ref else ''):>10}")
    print()
    print(f"{'stage':<20}{'params':>10}{'paper':>10}{'diff':>9}")
    for s, n in info["stages"].items():
        paper = info.get("paper_stages", {}).get(s)
        diff = f"{(n / paper - 1) * 100:+.1f}%" if paper else ""
        print(f"{'stage ' + str(s):<20}{n:>10,}{(f'{paper:,}' if paper else ''):>10}{diff:>9}")
    if "ctn_vs_hivt64" in info:
        rel = info["ctn_vs_hivt64"]
        verdict = "within" if abs(rel) <= CTN_TOLERANCE else "OUTSIDE"
        print(f"\nCTN {info['stages'][1]:,} vs HiVT-64 {HIVT64_PARAMS['total']:,}: {rel * 100:+.2f}% ({verdict} {CTN_TOLERANCE:.0%})")
    return 0
