"""A file system that fills up on cue, for the full-disk tests: writes to chosen files fail with ENOSPC.

`FullDisk` patches the two calls every write of the project ends in: `os.replace` (atomic_io's
whole-file writes: logs, summaries, reports, charts, GIFs, shards, checkpoints) and `os.write`
(the O_APPEND lines of episodes.jsonl, lock files). A write to a file whose name matches one of
`names` (fnmatch patterns) inside the folder `under` fails with OSError(ENOSPC) from the
`after`-th such write on, until `free()` is called, as a disk that someone then cleans up. Files
elsewhere (the test run's own caches) are never touched.
"""
from __future__ import annotations

import errno
import fnmatch
import os
from pathlib import Path


class FullDisk:
    """Make writes to files named like `names` under `under` fail with ENOSPC, from the `after`-th
    one on (0: the first)."""

    def __init__(self, monkeypatch, under: Path, *names: str, after: int = 0) -> None:
        self.under, self.names, self.after = Path(under).resolve(), names, after
        self.matched = 0
        self.full = True
        self._replace, self._write = os.replace, os.write
        monkeypatch.setattr(os, "replace", self.replace)
        monkeypatch.setattr(os, "write", self.write)

    def free(self) -> None:
        """Someone made room: every write succeeds from now on."""
        self.full = False

    def _fails(self, path: str) -> bool:
        if not self.full or not any(fnmatch.fnmatch(Path(path).name, n) for n in self.names):
            return False
        if not Path(path).resolve().is_relative_to(self.under):
            return False
        self.matched += 1
        return self.matched > self.after

    def replace(self, src, dst, *args, **kwargs):
        if self._fails(os.fspath(dst)):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._replace(src, dst, *args, **kwargs)

    def write(self, fd: int, data) -> int:
        try:
            path = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            path = ""
        if self._fails(path):
            self._write(fd, bytes(data)[: len(data) // 2])  # a part of it reached the disk
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._write(fd, data)
