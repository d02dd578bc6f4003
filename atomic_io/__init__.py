"""Atomic file writes: a temporary file in the same folder, then `os.replace`.

A reader (or a resumed run) sees either the old file or the new one, never half of one.
A base package below `predictor` and `sim`: `predictor` writes its checkpoints, shards and
metrics through it, `sim` its logs, summaries and reports. It imports only the standard library.
`atomic_io.dir_lock`: one writer per directory (a lock file naming its holder), held by the
commands that write a run directory or a dataset folder.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

#: Permissions of written files (mkstemp creates 0600).
FILE_MODE = 0o644


def write_atomic(path: str | os.PathLike, write: Callable[[str], None], make_parents: bool = True) -> Path:
    """Call `write(tmp_path)` to fill a temporary file, then move it onto `path`; returns the path."""
    path = Path(path)
    if make_parents:
        path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write `text` to `path` atomically, creating the parent folder."""
    return write_atomic(path, lambda tmp: Path(tmp).write_text(text))


def write_bytes_atomic(path: str | os.PathLike, data: bytes, make_parents: bool = True) -> Path:
    """Write `data` to `path` atomically."""
    return write_atomic(path, lambda tmp: Path(tmp).write_bytes(data), make_parents=make_parents)
