"""The run directory (`pioformer run --out DIR`, `pioformer compare --out DIR`): its one definition.

  episodes.jsonl     one JSON line per finished episode (identity, metrics, provenance, log path),
                     appended by the main process with one O_APPEND write each
  logs/<key>.npz     one episode log each (sim/loop/episode_log.py), written atomically BEFORE its line
  summary.json       aggregates per scenario and per interaction level (sim/evaluation/experiment.py)
  comparison.json    `pioformer compare` only: per group estimates and paired differences
  report.html/.md    sim/evaluation/report.py, with its figures in report_files/

An episode's key is "<scenario>__<policy>__seed<seed>". Resume: an episode is done when its
line is in episodes.jsonl. A killed run leaves at most a torn last line (dropped on restart)
and logs without lines (re-run and overwritten), so a re-run neither loses nor repeats one.
Appending a line is the one write here that is not a whole-file replace (predictor.atomic_io):
a single O_APPEND write of a whole line, then fsync, is what makes the torn-line rule hold.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from predictor.atomic_io import write_text_atomic
from sim.loop.episode_log import LOG_SUFFIX

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
COMPARISON_FILE = "comparison.json"
LOG_DIR = "logs"
REPORT_HTML = "report.html"
REPORT_MD = "report.md"
#: The report's figures and GIFs, relative to the run directory.
FILES_DIR = "report_files"


def episode_key(scenario: str, policy: str, seed: int) -> str:
    """The key of one episode in episodes.jsonl and the stem of its log file."""
    return f"{scenario}__{policy}__seed{seed}"


def log_rel(key: str) -> str:
    """The path of an episode's log relative to the run directory."""
    return f"{LOG_DIR}/{key}{LOG_SUFFIX}"


def json_safe(value: Any) -> Any:
    """Plain JSON types; non-finite floats become None (they never reach a report as NaN)."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(float(value)) else None
    return value


def read_episodes(run_dir: Path) -> list[dict[str, Any]]:
    """The lines of `run_dir/episodes.jsonl` (a torn last line from a kill is skipped)."""
    path = Path(run_dir) / EPISODES_FILE
    rows = []
    if not path.is_file():
        return rows
    with open(path) as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue
    return rows


def done_keys(run_dir: Path) -> set[str]:
    """Keys of the episodes in episodes.jsonl; a torn last line (killed mid-write) is removed."""
    path = Path(run_dir) / EPISODES_FILE
    if not path.is_file():
        return set()
    keys, good, torn = set(), [], False
    for raw in path.read_text().splitlines():
        if not raw.strip():
            continue
        try:
            keys.add(json.loads(raw)["key"])
            good.append(raw)
        except (json.JSONDecodeError, KeyError, TypeError):
            torn = True
    if torn:
        write_text_atomic(path, "".join(g + "\n" for g in good))
    return keys


def append_episode(run_dir: Path, line: dict[str, Any]) -> None:
    """Append one JSON line to episodes.jsonl with a single O_APPEND write, then fsync."""
    data = (json.dumps(json_safe(line), sort_keys=True, allow_nan=False) + "\n").encode()
    fd = os.open(Path(run_dir) / EPISODES_FILE, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
