"""`pioformer report DIR`: rebuild a run's HTML/Markdown report (tables, plots, GIFs) from its logs."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="a run directory written by `pioformer run` or `pioformer compare`")
    parser.add_argument("--no-gif", action="store_true", help="skip rendering the episode GIFs")


def main(args: argparse.Namespace) -> int:
    from sim.evaluation.report import build_report

    path = build_report(args.run_dir, gifs=not args.no_gif)
    print(f"report: {path} (Markdown twin: {path.with_suffix('.md')})")
    return 0
