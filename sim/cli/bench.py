"""`pioformer bench TARGET`: benchmarks that print JSON (and optionally write it)."""
from __future__ import annotations

import argparse
import importlib

#: Benchmark target -> module exposing `add_arguments(parser)` and `main(args) -> int`.
TARGETS = {
    "planner": "planner.bench",
    "planner-recorded": "sim.bench.planner_recorded",
    "predictor": "predictor.bench",
    "generate": "sim.bench.generate",
    "loop": "sim.bench.loop",
    "highway-queries": "sim.bench.highway_queries",
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="target", required=True, metavar="TARGET")
    for name, module in TARGETS.items():
        mod = importlib.import_module(module)
        p = sub.add_parser(name, help=(mod.__doc__ or "").strip().splitlines()[0])
        mod.add_arguments(p)
        p.set_defaults(_bench_main=mod.main)


def main(args: argparse.Namespace) -> int:
    return int(args._bench_main(args) or 0)
