"""Task packages. Each exposes ``cli`` with add_train_args/train/add_evaluate_args/evaluate."""

from __future__ import annotations

import importlib

from fapl_jax.errors import UserError

TASKS = {
    "classification": "tasks.classification.cli",
    "localization": "tasks.localization.cli",
    "reorientation": "tasks.reorientation.cli",
}


def load_task_cli(name: str):
    """The CLI module of task ``name``; a one-line UserError for an unknown task."""
    if name not in TASKS:
        raise UserError(f"unknown task {name!r}: use --task one of {', '.join(sorted(TASKS))}")
    return importlib.import_module(TASKS[name])
