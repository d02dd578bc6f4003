"""`pioformer dataset-stats DIR`: windows and scored agents per scene, split and interaction level,
speed clamps, agents and scored agents per window, each scored agent's neighbours per level
(sim/data/stats.py)."""
from __future__ import annotations

import argparse
import json


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset folder (holds manifest.json)")
    parser.add_argument("--json", action="store_true",
                        help="print the counts and the distributions of agents per window as JSON")


def main(args: argparse.Namespace) -> int:
    from predictor.manifest import MANIFEST, read_manifest
    from predictor.shards import FORMAT_VERSION, OLDER_VERSIONS
    from sim.data.stats import agents_table, format_stats
    from sim.errors import ArgumentError

    manifest = read_manifest(args.dir, with_counts=True)
    version = manifest.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        held = OLDER_VERSIONS.get(version, "an unknown layout") if isinstance(version, int) else "an unknown layout"
        made_by = (manifest.get("generation") or {}).get("command") or f"pioformer generate --out {args.dir}"
        raise ArgumentError(f"{args.dir}/{MANIFEST}: format version {version!r} ({held}), not {FORMAT_VERSION}; "
                            f"regenerate the dataset with `{made_by}` (it regenerates every shard of another version)")
    if args.json:
        print(json.dumps({**manifest["counts"], "distributions": agents_table(manifest)}, indent=2))
    else:
        print(format_stats(manifest))
    return 0
