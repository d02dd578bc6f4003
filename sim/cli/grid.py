"""The options of a closed-loop task grid, shared by `pioformer run` and `pioformer compare`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Iterable

from cli_values import int_at_least
from sim.errors import ArgumentError
from sim.loop.runner import BACKENDS, EpisodeTask, make_tasks, read_planner_overrides
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, TRAFFIC_MODE_MEANINGS, TRAFFIC_MODES, check_traffic_mode

#: Worker processes by default.
DEFAULT_WORKERS = 2
#: Closed-loop seeds start here: no dataset uses them (the default dataset's run from 0).
CLOSED_LOOP_FIRST_SEED = 100_000


def traffic_mode_value(text: str) -> str:
    """An argparse type: a traffic mode (sim/scene/traffic_mode.py), else a usage error naming the choices."""
    try:
        return check_traffic_mode(text, field="")
    except ArgumentError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_traffic_argument(parser: argparse.ArgumentParser, what: str) -> None:
    """--traffic {default,reactive}: the background traffic `what` runs with."""
    modes = "; ".join(f"{m}: {TRAFFIC_MODE_MEANINGS[m]}" for m in TRAFFIC_MODES)
    parser.add_argument("--traffic", type=traffic_mode_value, default=DEFAULT_TRAFFIC, metavar="{" + ",".join(TRAFFIC_MODES) + "}",
                        help=f"background traffic {what} ({modes}; default {DEFAULT_TRAFFIC})")


def add_grid_arguments(parser: argparse.ArgumentParser, episodes: int, out: str | None) -> None:
    """--episodes (default `episodes`), --seed, --allow-dataset-seeds, --out (default `out`; required if
    None), --workers, --backend, --gif, --max-steps, --planner-config, --traffic. Scenario and policy options
    are the command's."""
    parser.add_argument("--episodes", type=int_at_least(1), default=episodes, help="episodes (seeds) per scenario and policy")
    parser.add_argument("--seed", type=int_at_least(0), default=CLOSED_LOOP_FIRST_SEED,
                        help="first seed; episode i uses seed + i, the same seeds for every policy "
                             f"(default {CLOSED_LOOP_FIRST_SEED}: no dataset uses it)")
    parser.add_argument("--allow-dataset-seeds", action="store_true",
                        help="allow seeds the default dataset also uses (its predictors trained on those episodes)")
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
    add_traffic_argument(parser, "the episodes run with")


def dataset_seed_overlap(scenarios: Iterable[str], first: int, count: int) -> dict[str, tuple[int, int]]:
    """{scenario: (first, last) of the default dataset's episode seeds} for the scenarios whose
    dataset seeds intersect first .. first + count - 1 (sim/data/dataset.py DEFAULT_DATASET)."""
    from sim.data.dataset import DEFAULT_DATASET

    last = first + count - 1
    out = {}
    for name in scenarios:
        n = DEFAULT_DATASET.episodes.get(name)
        if n:
            lo, hi = DEFAULT_DATASET.seed, DEFAULT_DATASET.seed + n - 1
            if first <= hi and lo <= last:
                out[name] = (lo, hi)
    return out


def check_seeds(scenarios: Iterable[str], first: int, count: int, allow_dataset_seeds: bool) -> None:
    """Refuse closed-loop seeds the default dataset trains or validates on, unless allowed."""
    overlap = dataset_seed_overlap(scenarios, first, count)
    if not overlap:
        return
    ranges = ", ".join(f"{k} {lo}-{hi}" for k, (lo, hi) in overlap.items())
    if allow_dataset_seeds:
        print(f"note: seeds {first}-{first + count - 1} are also default-dataset episode seeds ({ranges}); "
              "the predictors may have trained on these episodes", file=sys.stderr)
        return
    raise ArgumentError(
        f"--seed {first} with --episodes {count} uses seeds {first}-{first + count - 1}, which overlap the default "
        f"dataset's episode seeds ({ranges}): the predictors trained on those episodes. Use --seed "
        f"{CLOSED_LOOP_FIRST_SEED} (the default) or pass --allow-dataset-seeds"
    )


def grid_tasks(args: argparse.Namespace, scenarios: list[str], policies: list[str]) -> list[EpisodeTask]:
    """The scenario x policy x seed tasks of parsed grid options; seeds the default dataset uses are
    refused unless --allow-dataset-seeds (check_seeds), and so is a run directory that holds episodes of
    another traffic mode (sim/loop/run_dir.py check_run_traffic)."""
    from sim.loop.run_dir import check_run_traffic

    check_seeds(scenarios, args.seed, args.episodes, args.allow_dataset_seeds)
    check_run_traffic(args.out, args.traffic)
    return make_tasks(scenarios, policies, args.episodes, args.seed, args.max_steps,
                      read_planner_overrides(args.planner_config), args.traffic)


def run_grid_tasks(args: argparse.Namespace, tasks: list[EpisodeTask], out_dir, command: str) -> bool:
    """Run (or resume) the grid's episodes into `out_dir` and say how many ran; False, with the first
    error on stderr, when every episode failed (the caller then exits EXIT_ALL_FAILED)."""
    from sim.evaluation.experiment import all_failed, run_grid

    ran, skipped = run_grid(tasks, out_dir, workers=args.workers, backend=args.backend)
    print(f"{ran} episodes run, {skipped} already done in {out_dir}")
    failure = all_failed(out_dir, tasks)
    if failure:
        print(f"pioformer {command}: error: {failure}", file=sys.stderr)
        return False
    return True


def disk_full_advice(args: argparse.Namespace, command_line: str) -> str:
    """What a full disk left safe in the run directory and how to finish (sim/cli/__init__.py)."""
    from sim.loop.run_dir import EPISODES_FILE, read_episodes

    out = Path(args.out)
    finished = sum(not r.get("error") for r in read_episodes(out))
    return (f"The {finished} finished episodes in {out / EPISODES_FILE} and their logs are whole. Free space, then "
            f"run `{command_line}` again: it runs only the episodes not yet done, each once, then writes the "
            "summary and the report")
