"""The run directory's lock: one writer per run directory (`pioformer run`, `compare`, `report`).

Two sweeps on one --out would each run every episode and append it to episodes.jsonl (each
episode twice) and each rewrite the summary and the report. The command that creates
RUN_LOCK_FILE first holds the directory; another one fails at once, naming the holder (host,
PID, start time) and how to proceed. The mechanism (exclusive creation, stale take-over on the
same host, release on exit, exception and SIGTERM) is atomic_io.dir_lock's. Only the command's
main process holds it; the episode runner's worker processes do not take it.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

from atomic_io.dir_lock import LockHolder, hold_directory

#: The lock file, relative to the run directory.
RUN_LOCK_FILE = "run.lock"


@contextmanager
def run_dir_lock(run_dir: str | os.PathLike, command: str) -> Iterator[LockHolder]:
    """Hold the run directory `run_dir` (created if missing) for `command` (e.g. "pioformer run")."""
    with hold_directory(run_dir, RUN_LOCK_FILE, command) as holder:
        yield holder
