"""`pioformer before-after BEFORE AFTER`: one policy in two runs of the same grid, paired by seed.

Re-scores both runs' episodes from their logs (sim/evaluation/before_after.py), prints the
Markdown table and writes before-after.json and before-after.md atomically into --out. The policy
(default: the experiment's primary), the progress baseline (its reference) and the targets
(`[[before_after.targets]]`) come from the experiment file (--experiment; default: the shipped one).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from sim.cli.compare import add_experiment_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("before", metavar="BEFORE", help="run directory of the grid before the change (with its logs/)")
    parser.add_argument("after", metavar="AFTER", help="run directory of the same grid after the change")
    parser.add_argument("--policy", default=None, help="the policy compared (default: the experiment's primary policy)")
    parser.add_argument("--out", default=None, help="folder for before-after.json/.md (default: AFTER)")
    add_experiment_argument(parser)


def main(args: argparse.Namespace) -> int:
    from atomic_io import write_text_atomic
    from sim.evaluation.before_after import before_after, format_markdown, load_rows
    from sim.evaluation.experiment_file import load_experiment
    from sim.loop.run_dir import json_safe

    experiment = load_experiment(args.experiment)
    result = before_after(load_rows(args.before), load_rows(args.after), args.policy or experiment.primary, experiment)
    text = format_markdown(result, Path(args.before).name, Path(args.after).name)
    out = Path(args.out if args.out is not None else args.after)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "before-after.json", json.dumps(json_safe(result), indent=1) + "\n")
    write_text_atomic(out / "before-after.md", text)
    print(text, end="")
    print(f"wrote {out / 'before-after.md'} and before-after.json")
    return 0
