"""`pioformer dataset-stats DIR`: sample counts per scene, split and interaction level (sim/data/stats.py)."""
from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset folder (holds manifest.json)")
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")


def main(args: argparse.Namespace) -> int:
    from predictor.manifest import read_manifest
    from sim.data.stats import format_stats

    manifest = read_manifest(args.dir, with_counts=True)
    if args.json:
        print(json.dumps(manifest["counts"], indent=2))
    else:
        print(format_stats(manifest))
    return 0
