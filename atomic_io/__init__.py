"""Atomic file writes: a temporary file in the same folder, then `os.replace`.

A reader (or a resumed run) sees either the old file or the new one, never half of one.
A base package below `predictor` and `sim`: `predictor` writes its checkpoints, shards and
metrics through it, `sim` its logs, summaries and reports. It imports only the standard library.
`atomic_io.dir_lock`: one writer per directory (a lock file naming its holder), held by the
commands that write a run directory or a dataset folder.

A full disk is an ordinary error: a write that fails because the file system has no room
(ENOSPC, or EDQUOT, a quota reached) raises `DiskFullError` naming the file it was writing,
after removing its temporary file; the file it would have replaced is unchanged. The CLI
(sim/cli/__init__.py) prints it as one line saying what is safe and how to finish.
"""
from __future__ import annotations

import errno
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

#: Permissions of written files (mkstemp creates 0600).
FILE_MODE = 0o644
#: The errno values of a write that found no room: no space left on the device, disk quota exceeded.
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})


class DiskFullError(OSError):
    """A write found no room on its file system; `filename` is the file it was writing.

    Raised as DiskFullError(errno, strerror, filename), so that it pickles (worker processes
    hand it to the main process) like any OSError."""

    @property
    def path(self) -> str:
        return str(self.filename)


def disk_full_cause(exc: BaseException) -> OSError | None:
    """The OSError with a DISK_FULL_ERRNOS errno that `exc` is or was raised from (its
    __cause__ / __context__ chain: a library may wrap the write's error in its own); else None."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, OSError) and current.errno in DISK_FULL_ERRNOS:
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


@contextmanager
def naming_a_full_disk(path: str | os.PathLike) -> Iterator[None]:
    """Within the body, an error that a full disk caused becomes DiskFullError naming `path`."""
    try:
        yield
    except DiskFullError:
        raise
    except BaseException as exc:
        cause = disk_full_cause(exc)
        if cause is None:
            raise
        raise DiskFullError(cause.errno, cause.strerror or os.strerror(cause.errno), str(path)) from exc


def _sync(path: str) -> None:
    """Flush a written file to its device, so that a late ENOSPC (delayed allocation, network file
    systems) shows here, before the file replaces anything."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: str | os.PathLike, write: Callable[[str], None], make_parents: bool = True) -> Path:
    """Call `write(tmp_path)` to fill a temporary file, then move it onto `path`; returns the path.

    DiskFullError (naming `path`) when the file system has no room; the old file is then unchanged."""
    path = Path(path)
    with naming_a_full_disk(path):
        if make_parents:
            path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
        os.close(fd)
        try:
            write(tmp)
            os.chmod(tmp, FILE_MODE)
            _sync(tmp)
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


def copy_atomic(source: str | os.PathLike, path: str | os.PathLike) -> Path:
    """Copy the file `source` onto `path` atomically (its contents and modification time)."""
    return write_atomic(path, lambda tmp: shutil.copy2(source, tmp))
