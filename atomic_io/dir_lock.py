"""One writer per directory: a lock file holding its holder's host, PID and start time.

Two commands writing into one directory (two sweeps on one run directory, two dataset
generations into one folder) would each do the whole work and interleave their writes. The
first to create the lock file holds the directory; a second fails at once, naming the holder.

The lock file is created with O_CREAT | O_EXCL, so of two starters exactly one wins, and filled
with one write of its whole content (then fsync); a reader that finds it empty or unreadable
takes it as held by a holder still writing it. A lock of a process that is gone on this host
(a killed command) is stale: the next command takes it over with a one-line warning. A lock
from another host is never taken over: this host cannot tell whether that process still runs.
The holder releases the lock on normal exit, on an exception, on KeyboardInterrupt and on
SIGTERM (turned into SystemExit while the lock is held, so that `finally` runs).
"""
from __future__ import annotations

import errno
import json
import os
import signal
import socket
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from types import FrameType

from atomic_io import naming_a_full_disk

#: Permissions of the lock file.
LOCK_FILE_MODE = 0o644
#: Exit status of a command ended by SIGTERM while it held a lock (128 + the signal number).
EXIT_TERMINATED = 128 + signal.SIGTERM


class DirectoryLockedError(FileExistsError):
    """The directory is held by another command (its lock file exists and is not stale)."""


@dataclass(frozen=True)
class LockHolder:
    """Who holds a lock: host name, process id, start time (ISO 8601, UTC) and the command."""

    host: str
    pid: int
    started: str
    command: str

    def describe(self) -> str:
        return f"{self.command} (PID {self.pid} on host {self.host}, started {self.started})"


def _this_holder(command: str) -> LockHolder:
    return LockHolder(host=socket.gethostname(), pid=os.getpid(),
                      started=datetime.now(timezone.utc).isoformat(timespec="seconds"), command=command)


def read_holder(path: Path) -> LockHolder | None:
    """The holder written in the lock file at `path`; None when it is empty or not a lock's content."""
    try:
        data = json.loads(path.read_text())
        return LockHolder(host=str(data["host"]), pid=int(data["pid"]), started=str(data["started"]),
                          command=str(data["command"]))
    except (ValueError, KeyError, TypeError):
        return None


def _process_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it exists, owned by another user
        return True
    return True


def _is_stale(holder: LockHolder | None) -> bool:
    """True when the holder is a process of this host that is gone."""
    return holder is not None and holder.host == socket.gethostname() and not _process_exists(holder.pid)


def _create(path: Path, holder: LockHolder) -> bool:
    """Create the lock file exclusively with the holder's content; False when it already exists.

    A lock file that cannot be filled (a full disk: DiskFullError) is removed again, so that it
    does not read as held by a holder still writing it."""
    with naming_a_full_disk(path):
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, LOCK_FILE_MODE)
        except FileExistsError:
            return False
        try:
            try:
                data = (json.dumps(asdict(holder)) + "\n").encode()
                if os.write(fd, data) != len(data):
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
                os.fsync(fd)
            finally:
                os.close(fd)
        except BaseException:
            path.unlink(missing_ok=True)
            raise
    return True


def _locked_message(path: Path, directory: Path, holder: LockHolder | None) -> str:
    if holder is None:
        return (f"{directory} is locked by {path}, which is empty or unreadable (a command may be writing it). "
                f"If no command is writing into {directory}, remove {path} and run again")
    if holder.host != socket.gethostname():
        return (f"{directory} is in use by {holder.describe()}, another host: this host cannot tell whether that "
                f"process still runs. Wait for it to finish, or, if it is gone, remove {path} and run again")
    return (f"{directory} is in use by {holder.describe()}. Wait for it to finish, "
            f"or, if that process is gone, remove {path} and run again")


def acquire(directory: Path, lock_name: str, command: str) -> LockHolder:
    """Take the lock `directory/lock_name` for `command`, taking over a stale one with a warning;
    returns this process's holder. Raises DirectoryLockedError, naming the holder, when it is held."""
    path = directory / lock_name
    me = _this_holder(command)
    if _create(path, me):
        return me
    holder = read_holder(path)
    if not _is_stale(holder):
        raise DirectoryLockedError(_locked_message(path, directory, holder))
    # Take over only the stale lock read above: another starter may have taken it over meanwhile.
    if read_holder(path) == holder:
        path.unlink(missing_ok=True)
    if not _create(path, me):
        raise DirectoryLockedError(_locked_message(path, directory, read_holder(path)))
    print(f"warning: taking over the stale lock {path} of {holder.describe()}: that process is gone",
          file=sys.stderr)
    return me


def release(directory: Path, lock_name: str, holder: LockHolder) -> None:
    """Remove the lock file if it is still `holder`'s (a forked child or a take-over leaves it alone)."""
    path = directory / lock_name
    if holder.pid == os.getpid() and read_holder(path) == holder:
        path.unlink(missing_ok=True)


def _raise_terminated(signum: int, frame: FrameType | None) -> None:
    raise SystemExit(EXIT_TERMINATED)


@contextmanager
def hold_directory(directory: str | os.PathLike, lock_name: str, command: str) -> Iterator[LockHolder]:
    """Hold `directory` (created if missing) for the body: acquire, then release however the body ends.

    In the main thread SIGTERM raises SystemExit while the lock is held (the previous handler is
    restored afterwards), so a terminated command releases it too.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    holder = acquire(directory, lock_name, command)
    in_main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _raise_terminated) if in_main_thread else None
    try:
        yield holder
    finally:
        if in_main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
        release(directory, lock_name, holder)
