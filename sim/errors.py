"""sim's own error types: bad input, named where it was found.

Every one is a `ValueError` (callers that catch ValueError keep working); the `pioformer` CLI
prints the project's own error types as one line without a traceback (sim/cli/__init__.py).
A message names the option, file or field, what was found, what is expected and the fix.
"""
from __future__ import annotations


class SimInputError(ValueError):
    """Input sim cannot use: a command-line value, a file or a setting that breaks its contract."""


class ArgumentError(SimInputError):
    """A command-line value out of its range or inconsistent with another one."""


class PlannerOverrideError(SimInputError):
    """A --planner-config override the closed loop cannot run with (unknown field, wrong type, bad value)."""


class RunDirectoryError(SimInputError):
    """A run directory (episodes.jsonl, logs/) that cannot be used as it is."""
