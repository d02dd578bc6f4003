"""`pioformer dataset-stats DIR`: sample counts per scene, split and interaction level."""
from __future__ import annotations

import argparse
import json
from typing import Any, Mapping

from scenarios import InteractionLevel

LEVELS = tuple(level.label for level in InteractionLevel)
SPLITS = ("train", "val", "test")


def format_stats(manifest: Mapping[str, Any]) -> str:
    """A plain-text table of a manifest's counts (per scene: episodes, samples, split, level)."""
    c = manifest["counts"]
    header = ("scene", "episodes", "crashed", "samples") + SPLITS + LEVELS
    rows = []
    for name, s in c["per_scene"].items():
        total = max(s["samples"], 1)
        rows.append((name, str(s["episodes"]), str(s.get("crashed_episodes", "-")), str(s["samples"]),
                     *(str(s["splits"][k]) for k in SPLITS),
                     *(f"{s['levels'][k]} ({100 * s['levels'][k] / total:.0f}%)" for k in LEVELS)))
    total = max(c["samples"], 1)
    rows.append(("all", str(c["episodes"]), str(sum(s.get("crashed_episodes", 0) for s in c["per_scene"].values())),
                 str(c["samples"]), *(str(c["per_split"][k]["samples"]) for k in SPLITS),
                 *(f"{c['per_level'][k]} ({100 * c['per_level'][k] / total:.0f}%)" for k in LEVELS)))
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", help="dataset folder (holds manifest.json)")
    parser.add_argument("--json", action="store_true", help="print the counts as JSON")


def main(args: argparse.Namespace) -> int:
    from predictor.manifest import read_manifest

    manifest = read_manifest(args.dir)
    if args.json:
        print(json.dumps(manifest["counts"], indent=2))
    else:
        print(format_stats(manifest))
    return 0
