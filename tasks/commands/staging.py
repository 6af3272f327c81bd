"""Run folders built beside their output and swapped in at the end (``staged_folder``).

A run into ``out`` is built in the hidden sibling ``.NAME.partial`` (``staging_dir``; the
engine's ``fapl_jax.artifacts.public_path`` maps such paths back to ``out`` for messages) and
replaces ``out`` in one rename when it succeeds, so a failed or interrupted run leaves the
previous one whole, and its finished parts for the next attempt.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import shutil
from pathlib import Path
from typing import Callable

from tasks.commands import run_lock
from tasks.commands.run_lock import LOCK_NAME


def staging_dir(out: str | os.PathLike) -> Path:
    """The hidden sibling a run is built in before it replaces ``out``: ``.NAME.partial``."""
    out = Path(out)
    return out.parent / f".{out.name}.partial"


def _seed_from(src: Path, dst: Path) -> None:
    """Hard-link (copy where links fail) src's files into dst. Safe because every artifact is
    replaced by rename, never rewritten in place, so a link never changes the old run."""
    for item in src.iterdir():
        if item.name == LOCK_NAME:
            continue
        target = dst / item.name
        if item.is_dir():
            shutil.copytree(item, target, copy_function=_link_or_copy, dirs_exist_ok=True)
        elif not target.exists():
            _link_or_copy(item, target)


def _link_or_copy(src, dst) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux renameat2 RENAME_EXCHANGE); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def swap_in(work: Path, out: Path) -> None:
    """Make ``work`` the folder at ``out``; the old ``out`` (if any) is removed afterwards."""
    if not out.exists():
        os.rename(work, out)
        return
    if _exchange(work, out):
        shutil.rmtree(work)
        return
    trash = out.parent / f".{out.name}.old"
    shutil.rmtree(trash, ignore_errors=True)
    os.rename(out, trash)
    os.rename(work, out)
    shutil.rmtree(trash)


def _new_work(work: Path, out: Path) -> list[Path]:
    """Files in ``work`` that are not links to (or the lock of) the run in ``out``: the
    resumable work a failed run would lose if its staging folder were removed."""
    found = []
    for item in work.rglob("*"):
        if item.is_dir() or item.name == LOCK_NAME and item.parent == work:
            continue
        twin = out / item.relative_to(work)
        try:
            if twin.is_file() and os.path.samefile(item, twin):
                continue
        except OSError:
            pass
        found.append(item)
    return found


@contextlib.contextmanager
def staged_folder(out: str | os.PathLike, flag: str = "--out", recheck: Callable | None = None):
    """Yield the folder to build a run in; on success it replaces ``out`` in one rename.

    The run is built in ``staging_dir(out)``, which starts as links to ``out``'s files (so
    "train or reuse" still finds an unchanged pi0). The folder is locked for the whole run
    (`tasks.commands.run_lock`): a second run into the same ``out`` is refused, naming this one.
    ``recheck()`` runs once the lock is held (checks that another run may have made stale).
    If the body raises or is interrupted, ``out`` is untouched; the staging folder is kept
    when it holds resumable work (rerunning the same command continues there) and removed
    when it holds nothing new.
    """
    out = Path(out)
    work = staging_dir(out)
    existed = work.is_dir()
    with run_lock.hold(work, flag, out) as lock:
        try:
            if recheck is not None:
                recheck()
            if existed and any(p.name != LOCK_NAME for p in work.iterdir()):
                print(f"continuing the unfinished run in {work}")
            elif out.is_dir():
                _seed_from(out, work)
        except BaseException:
            if not existed:
                shutil.rmtree(work, ignore_errors=True)
            raise
        try:
            yield work
        except BaseException:
            if not _new_work(work, out):
                shutil.rmtree(work, ignore_errors=True)
            raise
        swap_in(work, out)
        run_lock.release_file(out / lock.name)
