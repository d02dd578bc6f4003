"""The `pioformer` command line.

Each subcommand is a module exposing `add_arguments(parser)` and `main(args) -> int`:
a thin argparse shim in sim/cli/ over the layer that does the work (sim's commands), or
predictor's / planner's own command modules. This file only lists them, so that
`pioformer --help` is instant and a subcommand imports torch or highway-env only when it runs.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from dataclasses import dataclass


@dataclass(frozen=True)
class Command:
    name: str
    module: str
    help: str


COMMANDS: tuple[Command, ...] = (
    Command("scenarios", "sim.cli.scenarios", "list the named scenarios (scene, traffic, route, interaction level)"),
    Command("generate", "sim.cli.generate", "roll out highway-env episodes and write a training dataset of scene samples"),
    Command("dataset-stats", "sim.cli.dataset_stats", "print a dataset's sample counts per scene, split and interaction level"),
    Command("model-info", "predictor.model_info", "print Pioformer's parameter counts per part and stage"),
    Command("train", "predictor.train", "train Pioformer (stage 1, 2, 3 or all) or the CTN baseline on a dataset"),
    Command("reproduce-predictor", "predictor.recipe",
            "the predictor study (Pioformer vs CTN over seeds, controls), resumable; keeps results/ to commit"),
    Command("evaluate", "predictor.evaluate", "open-loop Argoverse metrics (minADE/minFDE/MR/brier) of a predictor on a split"),
    Command("run", "sim.cli.run", "closed-loop episodes: predictor + planner drive the ego; writes a report"),
    Command("compare", "sim.cli.compare", "run the scenario x policy x seed grid and compare policies by interaction level"),
    Command("report", "sim.cli.report", "rebuild a run's HTML/Markdown report (tables, plots, GIFs) from its logs"),
    Command("evaluate-planning", "sim.cli.evaluate_planning", "open-loop planning check on dataset samples (paper Sec. 5.4.3)"),
    Command("planner-compile", "planner.compiled", "compile the planner's CasADi Functions to C once (minutes); planners then use them"),
    Command("bench", "sim.cli.bench", "benchmarks printing JSON: planner, predictor, generate, loop"),
)


def _top_parser() -> argparse.ArgumentParser:
    width = max(len(c.name) for c in COMMANDS)
    lines = "\n".join(f"  {c.name.ljust(width)}  {c.help}" for c in COMMANDS)
    return argparse.ArgumentParser(
        prog="pioformer",
        description=(
            "Pioformer-Sim: how much a better multi-agent trajectory predictor buys a planner "
            "in closed loop, on highway-env scenes."
        ),
        usage="pioformer <command> [options]",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=f"commands:\n{lines}\n\nRun `pioformer <command> --help` for a command's options.",
    )


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    top = _top_parser()
    if not argv or argv[0] in ("-h", "--help"):
        top.print_help()
        return 0
    by_name = {c.name: c for c in COMMANDS}
    command = by_name.get(argv[0])
    if command is None:
        top.print_usage(sys.stderr)
        print(
            f"pioformer: unknown command {argv[0]!r}; choose from: {', '.join(by_name)}",
            file=sys.stderr,
        )
        return 2
    module = importlib.import_module(command.module)
    parser = argparse.ArgumentParser(prog=f"pioformer {command.name}", description=command.help)
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    try:
        return int(module.main(args) or 0)
    except (ValueError, FileNotFoundError, FileExistsError, PermissionError) as exc:
        # Bad input: one clear line, no traceback.
        print(f"pioformer {command.name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pioformer {command.name}: interrupted", file=sys.stderr)
        return 130

