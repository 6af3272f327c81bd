"""Atomic writes, manifests and safe checkpoints (msgpack via flax.serialization; no pickle).

A checkpoint file holds ``{"schema", "manifest", "params"}``. Loading checks the schema, the
task and every parameter's shape against a template, so a checkpoint of another task or
another configuration is a one-line error rather than a crash deep inside JAX.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Any, Callable

import jax
import numpy as np
from flax import serialization

from fapl_jax.errors import UserError

CHECKPOINT_SCHEMA = "fapl-jax/checkpoint/1"


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], Any]) -> None:
    """Run ``write(fileobj)`` into a temp file beside ``path``, fsync, mode 0644, ``os.replace``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; shipped artifacts must be readable
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename is None:
            exc.filename = str(path)  # a full disk is reported with the file it was writing
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see `atomic_write`)."""
    atomic_write(path, lambda f: f.write(data))


def _strict_json(obj: Any) -> Any:
    """NaN/inf (e.g. tns when nothing passed) become null: strict JSON has no NaN."""
    if isinstance(obj, float):
        return obj if np.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict_json(v) for v in obj]
    return obj


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write strict JSON (NaN/inf as null) atomically."""
    text = json.dumps(_strict_json(obj), indent=2, sort_keys=True, allow_nan=False)
    atomic_write_bytes(path, (text + "\n").encode())


def code_version() -> str:
    """Package version plus the git commit (with '+dirty') when run from a checkout."""
    from fapl_jax import __version__

    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=root, text=True,
                             capture_output=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root, text=True, capture_output=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        rev, dirty = "", ""
    return f"{__version__}+{rev}{'.dirty' if dirty.strip() else ''}" if rev else __version__


def make_manifest(task: str, seed: int, config: dict, started: float, **extra) -> dict:
    """Provenance of an artifact: command, seed, config, versions, wall time."""
    import flax
    import optax

    return {
        "task": task,
        "seed": seed,
        "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "config": config,
        "code_version": code_version(),
        "versions": {"python": platform.python_version(), "jax": jax.__version__,
                     "flax": flax.__version__, "optax": optax.__version__,
                     "numpy": np.__version__},
        "platform": platform.platform(),
        "wall_time_s": round(time.time() - started, 3),
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **extra,
    }


def save_checkpoint(path: str | os.PathLike, params: Any, manifest: dict) -> str:
    """Serialize params (any pytree of arrays) with its manifest; returns the sha256."""
    state = serialization.to_state_dict(jax.tree_util.tree_map(np.asarray, params))
    blob = serialization.msgpack_serialize(
        {"schema": CHECKPOINT_SCHEMA, "manifest": json.dumps(manifest), "params": state})
    atomic_write_bytes(path, blob)
    return hashlib.sha256(blob).hexdigest()


def file_sha256(path: str | os.PathLike) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def verify_files(folder: str | os.PathLike, hashes: dict[str, str], fix: str) -> None:
    """Check that each ``folder/name`` exists and has the sha256 a manifest recorded."""
    for name, want in hashes.items():
        path = Path(folder) / name
        if not path.is_file():
            raise UserError(f"{path} is listed in the manifest but missing: {fix}")
        if file_sha256(path) != want:
            raise UserError(f"{path} does not match the sha256 in its manifest (changed or "
                            f"half-written): {fix}")


def read_run_manifest(folder: str | os.PathLike, task: str, required: tuple[str, ...]) -> dict:
    """The ``manifest.json`` of a checkpoint folder written by ``train.py --task task``.

    Checks that it parses, has the ``required`` keys, was made for ``task``, and that every
    file it lists has its recorded sha256. Any problem is a one-line UserError.
    """
    folder = Path(folder)
    fix = f"rebuild with `{rebuild_command(task, folder)}`"
    path = folder / "manifest.json"
    if not folder.is_dir():
        raise UserError(f"--checkpoints {folder}: the folder is missing; make one with "
                        f"`python train.py --task {task} --out runs/{task}`")
    if not path.is_file():
        raise UserError(f"--checkpoints {folder}: no manifest.json; {fix}")
    try:
        manifest = json.loads(path.read_text())
        other = manifest.get("task")
        if isinstance(other, str) and other != task:
            raise UserError(f"{folder} holds a {other} checkpoint; --task {task} needs one made "
                            f"by train.py --task {task}")
        missing = [k for k in ("task", "files", *required) if k not in manifest]
        files = dict(manifest.get("files", {}))
    except (ValueError, TypeError, AttributeError) as exc:
        raise UserError(f"--checkpoints {folder}: manifest.json is malformed ({exc!r}); {fix}")
    if missing:
        raise UserError(f"--checkpoints {folder}: manifest.json lacks {missing}; {fix}")
    verify_files(folder, files, fix)
    return manifest


def check_pi0_match(head_manifest: dict, pi0_path: str | os.PathLike,
                    head_path: str | os.PathLike, task: str) -> None:
    """Refuse a head whose manifest records another pi0 (sha256) than the folder's file:
    the folder mixes two runs. Heads written before heads recorded it are not checked."""
    want = head_manifest.get("pi0_sha256")
    if not want:
        return
    have = file_sha256(pi0_path)
    if have != want:
        raise UserError(f"{head_path} was trained against another pi0 (sha256 {want[:12]}) "
                        f"than {pi0_path} (sha256 {have[:12]}): the folder mixes two runs; "
                        f"rebuild it with `{rebuild_command(task, Path(head_path).parent)}`")


def _shape_mismatches(template: Any, loaded: Any) -> list[str]:
    flat_t = dict(jax.tree_util.tree_flatten_with_path(template)[0])
    flat_l = dict(jax.tree_util.tree_flatten_with_path(loaded)[0])
    problems = []
    for path, leaf in flat_t.items():
        name = jax.tree_util.keystr(path)
        if path not in flat_l:
            problems.append(f"missing {name}")
        elif np.shape(flat_l[path]) != np.shape(leaf):
            problems.append(f"{name} has shape {np.shape(flat_l[path])}, expected {np.shape(leaf)}")
    problems += [f"unexpected {jax.tree_util.keystr(p)}" for p in flat_l if p not in flat_t]
    return problems


def rebuild_command(task: str, folder: str | os.PathLike) -> str:
    """The train.py command that rebuilds ``folder`` and is accepted as it stands: the
    published path (not a staging folder), with --force where the folder holds a complete
    run or lies inside the shipped data/ (both refused without it)."""
    from fapl_jax.cli_checks import SHIPPED, _inside

    folder = public_path(folder)
    force = (folder / "manifest.json").is_file() or _inside(folder, SHIPPED)
    return f"python train.py --task {task} --out {folder}{' --force' if force else ''}"


def load_checkpoint(path: str | os.PathLike, template: Any, task: str,
                    hint: str | None = None) -> tuple[Any, dict]:
    """Load params shaped like ``template`` (a pytree with the expected shapes).

    Raises UserError (one line) on a missing/corrupt file, another task, or other shapes;
    it ends with ``hint`` (default: the command that rebuilds the folder).
    """
    path = Path(path)
    rebuild = hint or f"rebuild it with `{rebuild_command(task, path.parent)}`"
    if not path.is_file():
        raise UserError(f"checkpoint {path} not found: {rebuild}")
    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        schema, manifest = blob["schema"], json.loads(blob["manifest"])
        state = blob["params"]
    except Exception as exc:  # msgpack raises several types on garbage
        raise UserError(f"checkpoint {path} is not a fapl-jax checkpoint ({exc}): {rebuild}")
    if schema != CHECKPOINT_SCHEMA:
        raise UserError(f"checkpoint {path} has schema {schema!r}, expected "
                        f"{CHECKPOINT_SCHEMA!r}: {rebuild}")
    if manifest.get("task") != task:
        raise UserError(f"{path} holds a {manifest.get('task')} checkpoint; --task {task} needs "
                        f"one made by train.py --task {task}")
    problems = _shape_mismatches(serialization.to_state_dict(template), state)
    if problems:
        raise UserError(f"checkpoint {path} does not match this configuration "
                        f"({'; '.join(problems[:3])}): {rebuild}")
    return serialization.from_state_dict(template, state), manifest


def reusable_checkpoint(path: str | os.PathLike, template: Any, task: str,
                        want: dict) -> tuple[Any, dict] | None:
    """(params, manifest) of ``path`` if it loads and its manifest has every ``want`` entry,
    else None (saying why when the file exists but cannot be used): "train or reuse"."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        params, manifest = load_checkpoint(path, template, task)
    except UserError as exc:
        print(f"not reusing {path.name}: {exc}")
        return None
    if {k: manifest.get(k) for k in want} != want:
        return None
    print(f"reusing {path}")
    return params, manifest


# ------------------------------------------------------------------ staged run folders

def staging_dir(out: str | os.PathLike) -> Path:
    """The hidden sibling a run is built in before it replaces ``out``: ``.NAME.partial``."""
    out = Path(out)
    return out.parent / f".{out.name}.partial"


def _seed_from(src: Path, dst: Path) -> None:
    """Hard-link (copy where links fail) src's files into dst. Safe because every artifact is
    replaced by rename, never rewritten in place, so a link never changes the old run."""
    from fapl_jax.run_lock import LOCK_NAME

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


def public_path(path: str | os.PathLike) -> Path:
    """``path`` as it will be once its run is published: a ``.NAME.partial`` component (the
    staging folder) becomes ``NAME``. For messages and hints that outlive the staging folder."""
    parts = [p[1:-len(".partial")] if p.startswith(".") and p.endswith(".partial") and
             len(p) > len("..partial") else p for p in Path(path).parts]
    return Path(*parts) if parts else Path(path)


def _new_work(work: Path, out: Path) -> list[Path]:
    """Files in ``work`` that are not links to (or the lock of) the run in ``out``: the
    resumable work a failed run would lose if its staging folder were removed."""
    from fapl_jax.run_lock import LOCK_NAME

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
    (`fapl_jax.run_lock`): a second run into the same ``out`` is refused, naming this one.
    ``recheck()`` runs once the lock is held (checks that another run may have made stale).
    If the body raises or is interrupted, ``out`` is untouched; the staging folder is kept
    when it holds resumable work (rerunning the same command continues there) and removed
    when it holds nothing new.
    """
    from fapl_jax import run_lock

    out = Path(out)
    work = staging_dir(out)
    existed = work.is_dir()
    with run_lock.hold(work, flag, out) as lock:
        try:
            if recheck is not None:
                recheck()
            if existed and any(p.name != run_lock.LOCK_NAME for p in work.iterdir()):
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
