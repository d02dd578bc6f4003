"""`pioformer generate`: roll out highway-env episodes and write a dataset of scene windows, one sample
per window around the ego with every agent near it labelled (sim/data/dataset.py)."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from cli_values import int_at_least
from predictor.manifest import MANIFEST
from scenarios import SCENARIOS, parse_scenarios
from sim.errors import ArgumentError

#: Parallel worker processes by default.
DEFAULT_WORKERS = min(2, os.cpu_count() or 1)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sim.data.dataset import DEFAULT_DATASET as d

    parser.add_argument("--scenarios", default=None,
                        help=f"comma-separated scenario names or 'all' (default: all, known: {', '.join(SCENARIOS)})")
    parser.add_argument("--episodes", type=int_at_least(1), default=None,
                        help="episodes per scenario (default: the default dataset's per-scenario counts "
                             + ", ".join(f"{k} {v}" for k, v in d.episodes.items()) + ")")
    parser.add_argument("--seed", type=int_at_least(0), default=d.seed, help=f"first episode seed (default {d.seed}); seeds seed..seed+N-1")
    parser.add_argument("--out", default=None, help=f"output folder (default {d.out} for the default dataset; required otherwise)")
    parser.add_argument("--workers", type=int_at_least(1), default=DEFAULT_WORKERS, help="parallel worker processes (default 2)")
    parser.add_argument("--stride", type=int_at_least(1), default=d.stride, help=f"steps between window starts (default {d.stride} = 1 s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    from sim.cli.grid import add_traffic_argument

    add_traffic_argument(parser, "the episodes are generated with (a folder whose manifest names another mode is refused)")


def main(args: argparse.Namespace) -> int:
    from sim.data.dataset import DEFAULT_DATASET as d
    from sim.data.dataset import generate, plan_tasks
    from sim.data.stats import format_stats

    is_default = args.scenarios is None and args.episodes is None
    if args.out is None and not is_default:
        raise ArgumentError("--out DIR is required when --scenarios or --episodes is given "
                         f"(the default dataset goes to {d.out})")
    out = Path(args.out or d.out)
    scenarios = parse_scenarios(args.scenarios)
    for sc in scenarios:
        if args.episodes is None and sc.name not in d.episodes:
            raise ArgumentError(f"scenario {sc.name!r} has no default episode count: pass --episodes")
    episodes = {sc.name: (args.episodes if args.episodes is not None else d.episodes[sc.name]) for sc in scenarios}
    tasks = plan_tasks(scenarios, episodes, args.seed, args.stride, args.traffic)
    extra = {"command": "pioformer generate " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else "pioformer generate",
             "base_seed": args.seed, "default_dataset": is_default}
    manifest = generate(out, tasks, workers=args.workers, progress=not args.no_progress, extra=extra)
    c = manifest["counts"]
    print(f"wrote {out}/{MANIFEST}: {c['windows']} windows with {c['scored_agents']} scored agents from "
          f"{c['episodes']} episodes in {manifest['_elapsed_s']:.1f} s")
    print(format_stats(manifest))
    return 0


def disk_full_advice(args: argparse.Namespace, command_line: str) -> str:
    """What a full disk left safe in the dataset folder and how to finish (sim/cli/__init__.py)."""
    from sim.data.dataset import DEFAULT_DATASET, SHARD_DIR

    shards = Path(args.out or DEFAULT_DATASET.out) / SHARD_DIR
    return (f"The shards already in {shards} are whole. Free space, then run `{command_line}` again: it generates "
            "only the missing shards, then writes the manifest")
