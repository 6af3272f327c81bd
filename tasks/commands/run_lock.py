"""One writer per output folder: an exclusive lock file in the staging folder of a run.

The lock is a ``flock`` on ``<staging>/.lock``, held for the whole run. The kernel drops it
when the holder exits in any way (also ``kill -9``), so a lock file left by a dead process is
*stale* and the next run simply takes it over; there is no pid guessing and no race between
two runs that both find a stale lock. The file's content (pid, process start time, host,
command) only serves to name the holder in the refusal of a second run.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path

from fapl_jax.errors import UserError

LOCK_NAME = ".lock"


def _holder_record() -> dict:
    """What a second run prints about this one: pid, start time, host, command."""
    return {"pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S %Z", time.localtime()),
            "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:])}


def read_holder(lock: Path) -> dict:
    """The record in a lock file ({} when it is empty or unreadable)."""
    try:
        record = json.loads(lock.read_text() or "{}")
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def describe(record: dict) -> str:
    """'pid 123 on host, started 2025-01-01 10:00:00 UTC' (what is known of it)."""
    if not record:
        return "an unknown process"
    where = f" on {record['host']}" if record.get("host") else ""
    return f"pid {record.get('pid', '?')}{where}, started {record.get('started', '?')}"


def _try_lock(fd: int) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


@contextlib.contextmanager
def hold(folder: str | os.PathLike, flag: str, target: str | os.PathLike):
    """Hold the lock of ``folder`` (created if missing) while the body runs.

    A live holder: one-line UserError naming it (``flag target`` is the folder the user
    passed). A stale lock file (its holder is gone): taken over, with one line saying so.
    Yields the lock path. The file stays where it is on the way out (a kept staging folder
    then holds a stale lock, which the next run takes over); the caller removes it with
    `release_file` once the folder is published.
    """
    folder = Path(folder)
    fd, lock = _open_locked(folder)
    try:
        if fd is None:
            raise UserError(
                f"{flag} {target}: another run is writing it ({describe(read_holder(lock))}; "
                f"lock {lock}); wait for it to finish, stop it, or pass another {flag}")
        previous = read_holder(lock)
        if previous:
            print(f"taking over the stale lock of {describe(previous)}, which is no longer "
                  f"running ({lock})", file=sys.stderr)
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(_holder_record()) + "\n").encode(), 0)
        os.fsync(fd)
        yield lock
    finally:
        if fd is not None:
            os.close(fd)  # releases the flock


def _open_locked(folder: Path) -> tuple[int | None, Path]:
    """(fd holding the flock of ``folder/.lock``, path), or (None, path) when a live process
    holds it. Retries when the file was removed or replaced between open and flock (its
    folder published or deleted by the previous holder), so two runs never both hold it."""
    lock = folder / LOCK_NAME
    while True:
        folder.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        if not _try_lock(fd):
            os.close(fd)
            return None, lock
        try:
            same = os.stat(lock).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd, lock
        os.close(fd)


def release_file(lock: Path) -> None:
    """Remove a lock file we hold (before its folder is published or deleted)."""
    with contextlib.suppress(FileNotFoundError):
        lock.unlink()
