"""`pioformer report DIR`: rebuild a run's HTML/Markdown report (findings, tables, plots, GIFs) from its logs.

The experiment file (--experiment; default: the one shipped with the package) names the primary
policy, its opponents, the progress reference, the headroom's floor and ceiling and the targets.
The report is written under the run directory's lock (sim/loop/run_lock.py): not while a `run` or
`compare` writes into it.
"""
from __future__ import annotations

import argparse
from pathlib import Path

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
    from sim.loop.run_lock import run_dir_lock

    experiment = load_experiment(args.experiment)
    run_dir = Path(args.run_dir)
    if not run_dir.is_dir():  # build_report names what is missing; there is nothing to lock
        path = build_report(run_dir, gifs=not args.no_gif, experiment=experiment, keep_gifs=args.keep_gifs)
    else:
        with run_dir_lock(run_dir, "pioformer report"):
            path = build_report(run_dir, gifs=not args.no_gif, experiment=experiment, keep_gifs=args.keep_gifs)
    print(f"report: {path} (Markdown twin: {path.with_suffix('.md')})")
    return 0


def disk_full_advice(args: argparse.Namespace, command_line: str) -> str:
    """What a full disk left safe and how to finish (sim/cli/__init__.py): a report only reads the run."""
    return (f"The run's episodes and logs in {args.run_dir} are untouched (a report only reads them). Free space, "
            f"then run `{command_line}` again")
