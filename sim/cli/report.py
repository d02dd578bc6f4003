"""`pioformer report DIR`: rebuild a run's HTML/Markdown report (findings, tables, plots, GIFs) from its logs.

The experiment file (--experiment; default: the one shipped with the package) names the primary
policy, its opponents, the progress reference, the headroom's floor and ceiling and the targets.
"""
from __future__ import annotations

import argparse

from sim.cli.compare import add_experiment_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("run_dir", metavar="DIR", help="a run directory written by `pioformer run` or `pioformer compare`")
    parser.add_argument("--no-gif", action="store_true", help="skip rendering the episode GIFs")
    parser.add_argument("--keep-gifs", action="store_true",
                        help="an episode GIF whose log is missing but whose GIF is already in report_files/ keeps "
                             "that GIF instead of being re-simulated from its seed")
    add_experiment_argument(parser)


def main(args: argparse.Namespace) -> int:
    from sim.evaluation.experiment_file import load_experiment
    from sim.evaluation.report import build_report

    path = build_report(args.run_dir, gifs=not args.no_gif, experiment=load_experiment(args.experiment),
                        keep_gifs=args.keep_gifs)
    print(f"report: {path} (Markdown twin: {path.with_suffix('.md')})")
    return 0
