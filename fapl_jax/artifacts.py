"""Manifests and safe checkpoints (msgpack via flax.serialization; no pickle), written atomically
through `fapl_jax.files` (whose `atomic_write`, `atomic_write_bytes`, `file_sha256` are re-exported).

A checkpoint file holds ``{"schema", "manifest", "params"}``. Loading checks the schema, the
task and every parameter's shape against a template, so a checkpoint of another task or
another configuration is a one-line error rather than a crash deep inside JAX.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from fapl_jax.errors import UserError
from fapl_jax.files import atomic_write, atomic_write_bytes, file_sha256  # noqa: F401 (re-exported)

__all__ = ["CHECKPOINT_SCHEMA", "atomic_write", "atomic_write_bytes", "atomic_write_json",
           "code_version", "make_manifest", "save_checkpoint", "file_sha256", "load_checkpoint",
           "public_path"]

CHECKPOINT_SCHEMA = "fapl-jax/checkpoint/1"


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


def load_checkpoint(path: str | os.PathLike, template: Any, task: str,
                    hint: str = "") -> tuple[Any, dict]:
    """Load params shaped like ``template`` (a pytree with the expected shapes).

    Raises UserError (one line) on a missing/corrupt file, another task, or other shapes;
    it ends with ``hint`` where given: what to do about it (the commands load run folders
    with the train.py command that rebuilds them as the hint).
    """
    path = Path(path)
    rebuild = f": {hint}" if hint else ""
    if not path.is_file():
        raise UserError(f"checkpoint {path} not found{rebuild}")
    try:
        blob = serialization.msgpack_restore(path.read_bytes())
        schema, manifest = blob["schema"], json.loads(blob["manifest"])
        state = blob["params"]
    except Exception as exc:  # msgpack raises several types on garbage
        raise UserError(f"checkpoint {path} is not a fapl-jax checkpoint ({exc}){rebuild}")
    if schema != CHECKPOINT_SCHEMA:
        raise UserError(f"checkpoint {path} has schema {schema!r}, expected "
                        f"{CHECKPOINT_SCHEMA!r}{rebuild}")
    if manifest.get("task") != task:
        raise UserError(f"{path} holds a {manifest.get('task')} checkpoint; --task {task} needs "
                        f"one made by train.py --task {task}")
    problems = _shape_mismatches(serialization.to_state_dict(template), state)
    if problems:
        raise UserError(f"checkpoint {path} does not match this configuration "
                        f"({'; '.join(problems[:3])}){rebuild}")
    return serialization.from_state_dict(template, state), manifest


def public_path(path: str | os.PathLike) -> Path:
    """``path`` as it will be once its run is published: a ``.NAME.partial`` component (the
    staging folder) becomes ``NAME``. For messages and hints that outlive the staging folder."""
    parts = [p[1:-len(".partial")] if p.startswith(".") and p.endswith(".partial") and
             len(p) > len("..partial") else p for p in Path(path).parts]
    return Path(*parts) if parts else Path(path)
