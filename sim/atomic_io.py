"""Atomic file writes: a temporary file in the same folder, then `os.replace`.

A reader (or a resumed run) sees either the old file or the new one, never half of one.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

#: Permissions of written files (mkstemp creates 0600).
FILE_MODE = 0o644


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write `text` to `path` atomically, creating the parent folder; returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
