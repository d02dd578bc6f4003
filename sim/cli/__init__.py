"""The `pioformer` command line.

Each subcommand is a module exposing `add_arguments(parser)` and `main(args) -> int`:
a thin argparse shim in sim/cli/ over the layer that does the work (sim's commands), or
predictor's / planner's own command modules. This file only lists them, so that
`pioformer --help` is instant and a subcommand imports torch or highway-env only when it runs.

A full disk ends any command with one line (exit status EXIT_DISK_FULL): the file it was writing,
what is safe, and the command that finishes the work. A command module may say the last two in
its own words with `disk_full_advice(args, command_line) -> str`; otherwise every file written
before is whole (atomic_io) and the same command line, run again once there is room, finishes.
"""
from __future__ import annotations

import argparse
import importlib
import shlex
import sys
from dataclasses import dataclass
from types import ModuleType

from atomic_io import DiskFullError, disk_full_cause


@dataclass(frozen=True)
class Command:
    name: str
    module: str
    help: str


COMMANDS: tuple[Command, ...] = (
    Command("scenarios", "sim.cli.scenarios", "list the named scenarios (scene, traffic, route, interaction level)"),
    Command("generate", "sim.cli.generate", "roll out highway-env episodes and write a training dataset of scene windows"),
    Command("dataset-stats", "sim.cli.dataset_stats", "print a dataset's windows and scored agents per scene, split and interaction level"),
    Command("model-info", "predictor.model_info", "print Pioformer's parameter counts per part and stage"),
    Command("train", "predictor.train", "train Pioformer (stage 1, 2, 3 or all) or the CTN baseline on a dataset"),
    Command("reproduce-predictor", "predictor.recipe",
            "the predictor study (Pioformer vs CTN over seeds, controls), resumable; keeps results/ to commit"),
    Command("train-shipped", "predictor.shipped_training",
            "train the shipped weights (Pioformer seed 0, then an equal-step CTN), calibrate and evaluate them; resumable"),
    Command("evaluate", "predictor.evaluate", "open-loop Argoverse metrics (minADE/minFDE/MR/brier) of a predictor on a split"),
    Command("calibrate", "predictor.calibrate",
            "fit a checkpoint's mode-probability temperature on a split (default val); stored in the checkpoint"),
    Command("run", "sim.cli.run", "closed-loop episodes: predictor + planner drive the ego; writes a report"),
    Command("compare", "sim.cli.compare", "run the scenario x policy x seed grid and compare policies by interaction level"),
    Command("before-after", "sim.cli.before_after", "one policy in two runs of the same grid (before / after a change), paired by seed"),
    Command("report", "sim.cli.report", "rebuild a run's HTML/Markdown report (tables, plots, GIFs) from its logs"),
    Command("evaluate-planning", "sim.cli.evaluate_planning", "open-loop planning check on dataset samples (paper Sec. 5.4.3)"),
    Command("planner-compile", "planner.compiled", "compile the planner's CasADi Functions to C once (minutes); planners then use them"),
    Command("bench", "sim.cli.bench", "benchmarks printing JSON: planner, predictor, generate, loop, highway-queries"),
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


#: The packages whose own ValueError subclasses are bad-input errors (predictor.errors, sim.errors,
#: scenarios.ScenarioError, the planner's): the CLI prints them as one line, without a traceback.
PROJECT_PACKAGES: tuple[str, ...] = ("predictor", "planner", "scenarios", "sim")
#: Errors about a path the user gave (a missing dataset, an existing run folder): one line too.
PATH_ERRORS: tuple[type[OSError], ...] = (FileNotFoundError, FileExistsError, PermissionError)
#: Exit status of a usage error (argparse's) and of bad input.
EXIT_BAD_INPUT = 2
#: Exit status of `run` / `compare` when every episode failed (each is retried on resume).
EXIT_ALL_FAILED = 1
EXIT_INTERRUPTED = 130
#: Exit status of a command stopped by a full disk (sysexits' EX_TEMPFAIL: run it again once there is room).
EXIT_DISK_FULL = 75


def is_bad_input(exc: BaseException) -> bool:
    """True for the project's own error types (a ValueError subclass defined in PROJECT_PACKAGES) and
    PATH_ERRORS; False for anything else, e.g. a plain ValueError raised inside numpy: a bug, shown in full."""
    if isinstance(exc, PATH_ERRORS):
        return True
    return any(isinstance(exc, ValueError) and cls.__module__.split(".")[0] in PROJECT_PACKAGES
               for cls in type(exc).__mro__)


def disk_full_message(module: ModuleType, args: argparse.Namespace, argv: list[str], exc: BaseException) -> str:
    """The one line of a command stopped by a full disk (`exc` is or was raised from an OSError with
    a disk-full errno, atomic_io.disk_full_cause): the file, what is safe, how to finish."""
    cause = disk_full_cause(exc)
    path = exc.filename if isinstance(exc, DiskFullError) else getattr(cause, "filename", None)
    reason = (getattr(cause, "strerror", None) or "no space left on device").lower()
    command_line = shlex.join(["pioformer", *argv])
    advise = getattr(module, "disk_full_advice", None)
    advice = advise(args, command_line) if advise is not None else (
        "Every file written before is whole (each write replaces a file whole or not at all). "
        f"Free space, then run `{command_line}` again")
    return " ".join(f"{reason} writing {path or 'a file'}. {advice}".split())


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns its exit status (argparse usage errors: 2, bad input: 2, success: 0).

    Bad input (is_bad_input) is printed as one line on stderr without a traceback, and so is a full
    disk (disk_full_message, exit status EXIT_DISK_FULL); any other exception propagates with its
    traceback.
    """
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
        return EXIT_BAD_INPUT
    module = importlib.import_module(command.module)
    parser = argparse.ArgumentParser(prog=f"pioformer {command.name}", description=command.help)
    module.add_arguments(parser)
    try:
        args = parser.parse_args(argv[1:])
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2), already printed
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        return int(module.main(args) or 0)
    except Exception as exc:
        if disk_full_cause(exc) is not None:
            print(f"pioformer {command.name}: error: {disk_full_message(module, args, argv, exc)}", file=sys.stderr)
            return EXIT_DISK_FULL
        if not is_bad_input(exc):
            raise
        message = " ".join(str(exc).split()) or type(exc).__name__
        print(f"pioformer {command.name}: error: {message}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"pioformer {command.name}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
