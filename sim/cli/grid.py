"""The options of a closed-loop task grid, shared by `pioformer run` and `pioformer compare`."""
from __future__ import annotations

import argparse

from predictor.cli_values import int_at_least
from sim.loop.runner import BACKENDS, EpisodeTask, make_tasks, read_planner_overrides

#: Worker processes by default.
DEFAULT_WORKERS = 2


def add_grid_arguments(parser: argparse.ArgumentParser, episodes: int, out: str | None) -> None:
    """--episodes (default `episodes`), --seed, --out (default `out`; required if None), --workers,
    --backend, --gif, --max-steps, --planner-config. Scenario and policy options are the command's."""
    parser.add_argument("--episodes", type=int_at_least(1), default=episodes, help="episodes (seeds) per scenario and policy")
    parser.add_argument("--seed", type=int_at_least(0), default=0,
                        help="first seed; episode i uses seed + i, the same seeds for every policy")
    if out is None:
        parser.add_argument("--out", required=True, help="run directory (resumed if it exists)")
    else:
        parser.add_argument("--out", default=out, help="run directory (resumed if it exists)")
    parser.add_argument("--workers", type=int_at_least(1), default=DEFAULT_WORKERS, help="worker processes")
    parser.add_argument("--backend", choices=BACKENDS, default="local", help="local processes or a Ray cluster")
    parser.add_argument("--gif", action="store_true", help="render GIFs of chosen episodes into the report")
    parser.add_argument("--max-steps", type=int_at_least(1), default=None, help="cut every episode after this many steps (smoke tests)")
    parser.add_argument("--planner-config", default=None,
                        help="planner overrides: a JSON object of PlannerConfig fields (nested weights/margins/solver), "
                             "inline or in a file; checked before the first episode")


def grid_tasks(args: argparse.Namespace, scenarios: list[str], policies: list[str]) -> list[EpisodeTask]:
    """The scenario x policy x seed tasks of parsed grid options."""
    return make_tasks(scenarios, policies, args.episodes, args.seed, args.max_steps,
                      read_planner_overrides(args.planner_config))
