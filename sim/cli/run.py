"""`pioformer run`: closed-loop episodes (predictor + planner drive the ego), then summary.json and a report.

The run directory's layout and resume rule: sim/loop/run_dir.py; its lock (one writer at a time):
sim/loop/run_lock.py.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from scenarios import DEFAULT_RUN_SCENARIOS, parse_scenarios
from sim.cli.grid import add_grid_arguments, disk_full_advice, grid_tasks, run_grid_tasks  # noqa: F401 - disk_full_advice: the CLI's

#: Defaults of the main job (`pioformer run` with no arguments): a few minutes on 2 cores.
DEFAULT_EPISODES = 3
DEFAULT_OUT = "runs/main"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The singular and the plural are both accepted, as by `pioformer compare`.
    parser.add_argument("--scenario", "--scenarios", dest="scenario", default=None,
                        help=f"scenario name, comma list or 'all' (default: {', '.join(DEFAULT_RUN_SCENARIOS)})")
    from sim.loop.policies.registry import FALLBACK_POLICIES, RUN_POLICIES

    parser.add_argument("--policy", "--policies", dest="policy", default=None,
                        help=f"comma list of policies (default: {','.join(RUN_POLICIES)}; "
                             f"falls back to {','.join(FALLBACK_POLICIES)} while no checkpoint ships)")
    add_grid_arguments(parser, episodes=DEFAULT_EPISODES, out=DEFAULT_OUT)
    parser.add_argument("--no-report", action="store_true", help="skip the report")


def main(args: argparse.Namespace) -> int:
    from sim.cli import EXIT_ALL_FAILED
    from sim.evaluation.experiment import finish_run
    from sim.loop.policies.registry import resolve_policies
    from sim.loop.run_lock import run_dir_lock

    scenarios = [s.name for s in parse_scenarios(args.scenario, default=DEFAULT_RUN_SCENARIOS)]
    policies = resolve_policies(args.policy)
    tasks = grid_tasks(args, scenarios, [p.name for p in policies])
    out_dir = Path(args.out)
    with run_dir_lock(out_dir, "pioformer run"):
        if not run_grid_tasks(args, tasks, out_dir, "run"):
            return EXIT_ALL_FAILED
        finish_run(out_dir, gifs=args.gif, report=not args.no_report)
    return 0
