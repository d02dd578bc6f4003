"""The run directory (`pioformer run --out DIR`, `pioformer compare --out DIR`): its one definition.

  episodes.jsonl     one JSON line per finished episode (identity, metrics, provenance, log path),
                     appended by the main process with one O_APPEND write each
  logs/<key>.npz     one episode log each (sim/loop/episode_log.py), written atomically BEFORE its line
  summary.json       aggregates per scenario and per interaction level (sim/evaluation/experiment.py)
  comparison.json    `pioformer compare` only: per group estimates and paired differences
  report.html/.md    sim/evaluation/report.py, with its figures in report_files/
  run.lock           present while a `run`, `compare` or `report` writes here: one writer at a
                     time (sim/loop/run_lock.py)

An episode's key is "<scenario>__<policy>__seed<seed>"; its line's "traffic" names the traffic mode
it ran with (sim/scene/traffic_mode.py; a line without it ran the default), and a run directory holds
one mode only (check_run_traffic). Resume: an episode is done when
episodes.jsonl holds a line of it without "error"; an episode that raised gets a line with its
"error" and "attempt" and is run again on resume, up to MAX_ATTEMPTS attempts in all, after
which it is failed for good (reported, never re-run). A killed run leaves at most a torn last
line and logs without lines (re-run and overwritten), so a re-run neither loses nor repeats one.
A line that is not a JSON object with LINE_FIELDS of their types (a torn line, `[1, 2]`, `null`)
is malformed: a resumed run removes such lines, every reader skips them with one warning.
Appending a line is the one write here that is not a whole-file replace (atomic_io):
a single O_APPEND write of a whole line, then fsync, is what makes the torn-line rule hold; an
append that finds the disk full takes its part-line back. A full disk ends a sweep (DiskFullError,
atomic_io) without recording the episode it was writing: it is no failure of that episode, so it
costs no attempt, and the same command re-runs it once there is room.
"""
from __future__ import annotations

import errno
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from atomic_io import naming_a_full_disk, write_text_atomic
from sim.errors import RunDirectoryError
from sim.loop.episode_log import LOG_SUFFIX
from sim.scene.traffic_mode import DEFAULT_TRAFFIC

EPISODES_FILE = "episodes.jsonl"
SUMMARY_FILE = "summary.json"
COMPARISON_FILE = "comparison.json"
LOG_DIR = "logs"
REPORT_HTML = "report.html"
REPORT_MD = "report.md"
#: The report's figures and GIFs, relative to the run directory.
FILES_DIR = "report_files"
#: Attempts of an episode that raises (the first run and two resumes), then it is failed for good.
MAX_ATTEMPTS = 3
#: Fields every line of episodes.jsonl has, with their JSON types.
LINE_FIELDS: dict[str, type] = {"key": str, "scenario": str, "policy": str, "seed": int, "level": str}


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


def is_episode_line(line: Any) -> bool:
    """True if a parsed line of episodes.jsonl is a JSON object with every LINE_FIELDS field of its type."""
    return isinstance(line, dict) and all(
        isinstance(line.get(k), t) and not isinstance(line.get(k), bool) for k, t in LINE_FIELDS.items())


def _parse_lines(path: Path) -> tuple[list[str], list[dict[str, Any]], int]:
    """(raw text, parsed line) of every well-formed line of episodes.jsonl, and the malformed count."""
    raws, lines, malformed = [], [], 0
    for raw in path.read_text(encoding="utf-8", errors="replace").splitlines():
        if not raw.strip():
            continue
        try:
            line = json.loads(raw)
        except json.JSONDecodeError:
            line = None
        if is_episode_line(line):
            raws.append(raw)
            lines.append(line)
        else:
            malformed += 1
    return raws, lines, malformed


def _warn_malformed(path: Path, count: int, fix: str) -> None:
    print(f"warning: {path}: {count} malformed line{'s' if count != 1 else ''} skipped (expected JSON objects with "
          f"{', '.join(LINE_FIELDS)}); {fix}", file=sys.stderr)


def read_episodes(run_dir: Path) -> list[dict[str, Any]]:
    """One line per episode of `run_dir/episodes.jsonl`, in file order: its line without "error" if
    it has one, else its latest failed line with "attempts" (how many times it failed).

    Malformed lines (is_episode_line) are skipped with one warning on stderr that counts them.
    """
    path = Path(run_dir) / EPISODES_FILE
    if not path.is_file():
        return []
    _, lines, malformed = _parse_lines(path)
    if malformed:
        _warn_malformed(path, malformed, "`pioformer run` with the same --out re-runs their episodes")
    by_key: dict[str, dict[str, Any]] = {}
    failures: dict[str, int] = {}
    for line in lines:
        key = line["key"]
        if line.get("error"):
            failures[key] = failures.get(key, 0) + 1
            if key in by_key and not by_key[key].get("error"):
                continue  # a success is never replaced by a failure
            line = dict(line, attempts=failures[key])
        by_key[key] = line
    return list(by_key.values())


def failed_attempts(run_dir: Path) -> dict[str, int]:
    """{key: failed attempts} of the episodes of episodes.jsonl that never finished without an error."""
    return {r["key"]: r["attempts"] for r in read_episodes(run_dir) if r.get("error")}


def run_traffic_modes(run_dir: Path) -> set[str]:
    """The traffic modes the episodes of a run directory ran with (a line without "traffic": the default)."""
    return {str(r.get("traffic") or DEFAULT_TRAFFIC) for r in read_episodes(run_dir)}


def check_run_traffic(run_dir: str | Path, traffic: str) -> None:
    """Refuse to run `traffic`-mode episodes into a run directory that holds another mode's: their keys
    would collide (one would be skipped as done) and their tables would mix."""
    other = sorted(run_traffic_modes(Path(run_dir)) - {traffic})
    if other:
        raise RunDirectoryError(f"{Path(run_dir) / EPISODES_FILE} holds episodes run with --traffic {other[0]}, not "
                                f"--traffic {traffic}: give another --out for {traffic} traffic, or pass --traffic "
                                f"{other[0]} to resume this run")


def done_keys(run_dir: Path) -> set[str]:
    """Keys of the episodes that need no more runs: finished, or failed MAX_ATTEMPTS times.

    Malformed lines (a torn last line from a kill, or a damaged file) are removed from episodes.jsonl,
    with one warning counting them.
    """
    path = Path(run_dir) / EPISODES_FILE
    if not path.is_file():
        return set()
    raws, _, malformed = _parse_lines(path)
    if malformed:
        _warn_malformed(path, malformed, "removed; their episodes are run again")
        write_text_atomic(path, "".join(r + "\n" for r in raws))
    return {r["key"] for r in read_episodes(run_dir)
            if not r.get("error") or r["attempts"] >= MAX_ATTEMPTS}


def append_episode(run_dir: Path, line: dict[str, Any]) -> None:
    """Append one JSON line to episodes.jsonl with a single O_APPEND write, then fsync.

    A write that finds no room (DiskFullError, atomic_io) or is cut short takes back what it wrote
    of the line (the file is truncated to its length before), so the lines before are untouched
    and no part of the line is left for the next append to run into."""
    path = Path(run_dir) / EPISODES_FILE
    data = (json.dumps(json_safe(line), sort_keys=True, allow_nan=False) + "\n").encode()
    with naming_a_full_disk(path):
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            before = os.fstat(fd).st_size
            try:
                if os.write(fd, data) != len(data):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
                os.fsync(fd)
            except BaseException:
                os.ftruncate(fd, before)
                raise
        finally:
            os.close(fd)
