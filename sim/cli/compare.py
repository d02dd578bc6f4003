"""`pioformer compare`: run the scenario x policy x seed grid and compare policies by interaction level.

The grid runs exactly as `pioformer run` (same run directory, resumable), then writes
comparison.json over every finished episode of the run directory, whichever invocation ran it
(sim/evaluation/compare.py: cells with collision types and CLS, paired differences, primary
comparisons, every pair, headroom, target verdicts) and the report, and prints the comparison.
The experiment file (--experiment; default: the one shipped with the package,
sim/evaluation/experiments/default.toml) names the primary policy, its opponents, the progress
reference, the headroom's floor and ceiling and the targets. Seeds start at 100000 by default; seeds of the default dataset are refused unless --allow-dataset-seeds
(sim/cli/grid.py). --traffic picks the background traffic (sim/scene/traffic_mode.py); comparison.json's
"traffic" names it, and a run directory holds one mode.
"""
from __future__ import annotations

import argparse
import json
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from scenarios import DEFAULT_RUN_SCENARIOS, parse_scenarios
from sim.cli.grid import add_grid_arguments, disk_full_advice, grid_tasks, run_grid_tasks  # noqa: F401 - disk_full_advice: the CLI's

DEFAULT_EPISODES = 20


def add_experiment_argument(parser: argparse.ArgumentParser) -> None:
    """--experiment FILE, shared by `pioformer compare` and `pioformer report`."""
    parser.add_argument("--experiment", metavar="FILE", default=None,
                        help="experiment file (TOML, docs/experiment-file.md): primary policy, opponents, progress "
                             "reference, headroom floor and ceiling, targets (default: the one shipped with the "
                             "package, sim/evaluation/experiments/default.toml)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # The plural and the singular are both accepted, as by `pioformer run`.
    parser.add_argument("--scenarios", "--scenario", dest="scenarios", default=None,
                        help=f"comma list of scenarios or 'all' (default: {', '.join(DEFAULT_RUN_SCENARIOS)})")
    parser.add_argument("--policies", "--policy", dest="policies", default=None,
                        help="comma list of policies (default: the experiment's primary policy, its opponents and "
                             "its reference)")
    add_experiment_argument(parser)
    add_grid_arguments(parser, episodes=DEFAULT_EPISODES, out=None)


def main(args: argparse.Namespace) -> int:
    from atomic_io import write_text_atomic
    from sim.cli import EXIT_ALL_FAILED
    from sim.evaluation.compare import comparison, format_comparison
    from sim.evaluation.experiment import finish_run
    from sim.evaluation.experiment_file import load_experiment
    from sim.loop.policies.registry import check_policies, parse_policies
    from sim.loop.run_dir import COMPARISON_FILE, json_safe, read_episodes
    from sim.loop.run_lock import run_dir_lock

    experiment = load_experiment(args.experiment)
    scenarios = [s.name for s in parse_scenarios(args.scenarios, default=DEFAULT_RUN_SCENARIOS)]
    policies = parse_policies(args.policies or ",".join(experiment.policies))
    check_policies(policies)
    names = [p.name for p in policies]
    if experiment.reference not in names:
        print(f"note: {experiment.reference} is not in --policies; no paired differences will be computed")
    out_dir = Path(args.out)
    tasks = grid_tasks(args, scenarios, names)
    with run_dir_lock(out_dir, "pioformer compare"):
        if not run_grid_tasks(args, tasks, out_dir, "compare"):
            return EXIT_ALL_FAILED
        # Every finished episode of the run directory, not only this invocation's: a grid run in passes
        # (the main policies at 100 seeds, others at 50 on some scenes) is compared as one.
        rows = [r for r in read_episodes(out_dir) if not r.get("error")]
        earlier = {r["key"] for r in rows} - {t.key for t in tasks}
        if earlier:
            print(f"note: the comparison also covers {len(earlier)} finished episodes of earlier invocations in {out_dir}")
        comp = comparison(rows, experiment)
        cells = Counter((r["scenario"], r["policy"]) for r in rows)
        comp.update(scenarios=_in_order(scenarios, (r["scenario"] for r in rows)),
                    policies=_in_order(names, (r["policy"] for r in rows)), seed=args.seed, traffic=args.traffic,
                    episodes_per_cell={f"{s}/{p}": n for (s, p), n in sorted(cells.items())})
        path = out_dir / COMPARISON_FILE
        write_text_atomic(path, json.dumps(json_safe(comp), indent=1, allow_nan=False))
        print(format_comparison(comp))
        print(f"comparison: {path}")
        finish_run(out_dir, gifs=args.gif, experiment=experiment)
    return 0


def _in_order(first: list[str], seen: Iterable[str]) -> list[str]:
    """first, then the other names of seen in order of appearance (each once)."""
    out = list(first)
    for name in seen:
        if name not in out:
            out.append(name)
    return out
