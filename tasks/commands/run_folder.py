"""A run folder as the commands read it: a checkpoint folder written by ``train.py``.

Its ``manifest.json`` (parsed, of the right task, every listed file with its recorded
sha256), checkpoints loaded with the command that rebuilds the folder as the fix, heads
checked against the pi0 beside them, and "train or reuse" of a checkpoint a rerun finds.
Every problem is a one-line :class:`UserError` that ends with the fix.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np

from fapl_jax import artifacts
from fapl_jax.errors import UserError
from tasks.commands.checks import SHIPPED, _inside


def param_template(init: Callable[..., Any], *args) -> Any:
    """Zeros shaped like ``init(*args)``'s params, traced, not run: a loader's template costs
    no initializer (eagerly, the localization heads' truncated normals took ~30 s of
    ``evaluate.py --task localization``)."""
    return jax.tree_util.tree_map(lambda x: np.zeros(x.shape, x.dtype),
                                  jax.eval_shape(init, *args))


def load_run_checkpoint(path: str | os.PathLike, template: Any,
                        task: str) -> tuple[Any, dict]:
    """`fapl_jax.artifacts.load_checkpoint` of a checkpoint in a run folder; its errors end
    with the command that rebuilds that folder."""
    hint = f"rebuild it with `{rebuild_command(task, Path(path).parent)}`"
    return artifacts.load_checkpoint(path, template, task, hint=hint)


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


def verify_files(folder: str | os.PathLike, hashes: dict[str, str], fix: str) -> None:
    """Check that each ``folder/name`` exists and has the sha256 a manifest recorded."""
    for name, want in hashes.items():
        path = Path(folder) / name
        if not path.is_file():
            raise UserError(f"{path} is listed in the manifest but missing: {fix}")
        if artifacts.file_sha256(path) != want:
            raise UserError(f"{path} does not match the sha256 in its manifest (changed or "
                            f"half-written): {fix}")


def check_pi0_match(head_manifest: dict, pi0_path: str | os.PathLike,
                    head_path: str | os.PathLike, task: str) -> None:
    """Refuse a head whose manifest records another pi0 (sha256) than the folder's file:
    the folder mixes two runs. Heads written before heads recorded it are not checked."""
    want = head_manifest.get("pi0_sha256")
    if not want:
        return
    have = artifacts.file_sha256(pi0_path)
    if have != want:
        raise UserError(f"{head_path} was trained against another pi0 (sha256 {want[:12]}) "
                        f"than {pi0_path} (sha256 {have[:12]}): the folder mixes two runs; "
                        f"rebuild it with `{rebuild_command(task, Path(head_path).parent)}`")


def rebuild_command(task: str, folder: str | os.PathLike) -> str:
    """The train.py command that rebuilds ``folder`` and is accepted as it stands: the
    published path (not a staging folder), with --force where the folder holds a complete
    run or lies inside the shipped data/ (both refused without it)."""
    folder = artifacts.public_path(folder)
    force = (folder / "manifest.json").is_file() or _inside(folder, SHIPPED)
    return f"python train.py --task {task} --out {folder}{' --force' if force else ''}"


def reusable_checkpoint(path: str | os.PathLike, template: Any, task: str,
                        want: dict) -> tuple[Any, dict] | None:
    """(params, manifest) of ``path`` if it loads and its manifest has every ``want`` entry,
    else None (saying why when the file exists but cannot be used): "train or reuse"."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        params, manifest = load_run_checkpoint(path, template, task)
    except UserError as exc:
        print(f"not reusing {path.name}: {exc}")
        return None
    if {k: manifest.get(k) for k in want} != want:
        return None
    print(f"reusing {path}")
    return params, manifest
