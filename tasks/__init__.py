"""Task packages. Each exposes ``cli`` with add_train_args/train/add_evaluate_args/evaluate."""

from __future__ import annotations

import argparse
import importlib
import sys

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


def run_command(kind: str, doc: str, seed_help: str, argv: list[str] | None = None) -> int:
    """Shared main of train.py (kind "train") and evaluate.py (kind "evaluate").

    Parses ``--task`` first so the task can add its own flags, then runs the task's command;
    a UserError is printed as one line and gives exit status 2.
    """
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--task")
    known, _ = pre.parse_known_args(argv)
    parser = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(sorted(TASKS))}")
    parser.add_argument("--seed", type=int, default=0, help=seed_help)
    try:
        cli = load_task_cli(known.task) if known.task else None
        if cli is not None:
            if kind == "train":
                parser.add_argument("--seeds", type=int, default=3,
                                    help="training seeds, vmapped together")
            getattr(cli, f"add_{kind}_args")(parser)
        args = parser.parse_args(argv)
        getattr(cli, kind)(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0
