"""`pioformer dataset-stats DIR`: sample counts per scene, split and interaction level, speed clamps,
agents per sample per scene and level (sim/data/stats.py)."""
from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset folder (holds manifest.json)")
    parser.add_argument("--json", action="store_true",
                        help="print the counts and the agents-per-sample distribution as JSON")


def main(args: argparse.Namespace) -> int:
    from predictor.manifest import read_manifest
    from sim.data.stats import agents_table, format_stats

    manifest = read_manifest(args.dir, with_counts=True)
    if args.json:
        print(json.dumps({**manifest["counts"], "agents_per_sample": agents_table(manifest)}, indent=2))
    else:
        print(format_stats(manifest))
    return 0
