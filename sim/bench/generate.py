"""Dataset generation throughput: windows and scored agents per second with 1 and 2 workers (JSON)."""
from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from atomic_io import write_text_atomic
from cli_values import int_at_least
from scenarios import parse_scenarios
from sim.errors import ArgumentError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenarios", default=None, help="comma-separated scenario names (default: all)")
    parser.add_argument("--episodes", type=int_at_least(1), default=4, help="episodes per scenario per run (default 4)")
    parser.add_argument("--workers", default="1,2", help="worker counts to time, comma-separated (default 1,2)")
    parser.add_argument("--seed", type=int_at_least(0), default=1_000_000, help="first episode seed (default 1000000)")
    parser.add_argument("--json", dest="json_out", default=None, help="also write the JSON to this file")


def main(args: argparse.Namespace) -> int:
    from sim.data.dataset import DEFAULT_DATASET, generate, plan_tasks

    if args.episodes < 1:
        raise ArgumentError(f"--episodes must be >= 1, got {args.episodes}")
    workers = [int(w) for w in str(args.workers).split(",") if w.strip()]
    if not workers or min(workers) < 1:
        raise ArgumentError(f"--workers must list counts >= 1, got {args.workers!r}")
    scenarios = parse_scenarios(args.scenarios)
    tasks = plan_tasks(scenarios, {s.name: args.episodes for s in scenarios}, args.seed, DEFAULT_DATASET.stride)
    runs = []
    shard_sets = []
    for w in workers:
        with tempfile.TemporaryDirectory(prefix="pioformer-bench-") as tmp:
            t = time.perf_counter()
            manifest = generate(tmp, tasks, workers=w, progress=False)
            elapsed = time.perf_counter() - t
            shard_sets.append({p.name: p.read_bytes() for p in (Path(tmp) / "shards").glob("*.npz")})
        windows, scored = manifest["counts"]["windows"], manifest["counts"]["scored_agents"]
        runs.append({
            "workers": w, "episodes": len(tasks), "windows": windows, "scored_agents": scored,
            "wall_s": round(elapsed, 3), "windows_per_s": round(windows / elapsed, 1),
            "scored_agents_per_s": round(scored / elapsed, 1), "episodes_per_s": round(len(tasks) / elapsed, 3),
        })
    result = {
        "benchmark": "generate",
        "scenarios": [s.name for s in scenarios],
        "episodes_per_scenario": args.episodes,
        "stride": DEFAULT_DATASET.stride,
        "window_radius_m": tasks[0].settings.window_radius_m,
        "score_radius_m": tasks[0].settings.score_radius_m,
        "runs": runs,
        "identical_shards_across_worker_counts": all(s == shard_sets[0] for s in shard_sets),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
        "note": "wall time includes worker start-up (spawn, imports); the machine may be shared",
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.json_out:
        write_text_atomic(args.json_out, text + "\n")
    return 0
