"""Task packages. Each exposes ``cli`` with add_train_args/train/add_evaluate_args/evaluate."""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path

from fapl_jax.cli_checks import OneLineParser, show_defaults
from fapl_jax.errors import UserError

TASKS = {
    "classification": "tasks.classification.cli",
    "localization": "tasks.localization.cli",
    "reorientation": "tasks.reorientation.cli",
}


ENTRY_POINT_GROUP = "fapl_jax.tasks"  # pyproject: [project.entry-points."fapl_jax.tasks"]
CLI_FUNCTIONS = ("add_train_args", "train", "add_evaluate_args", "evaluate")


def _entry_points() -> dict[str, str]:
    from importlib.metadata import entry_points

    return {ep.name: ep.value for ep in entry_points(group=ENTRY_POINT_GROUP)}


def load_task_cli(name: str):
    """The CLI module of task ``name``; a one-line UserError when there is none.

    ``name`` is a built-in task (``TASKS``), an entry point of group ``fapl_jax.tasks``, or an
    importable module path (``mypkg.mytask``; its ``cli`` submodule is tried too) that has
    the four functions add_train_args, train, add_evaluate_args, evaluate.
    """
    target = TASKS.get(name) or _entry_points().get(name) or name
    choices = f"use --task one of {', '.join(sorted(TASKS))}, or a module path like mypkg.mytask"
    if not all(part.isidentifier() for part in target.split(".")):
        raise UserError(f"unknown task {name!r}: {choices}")
    module = None
    for candidate in (target, f"{target}.cli"):
        try:
            module = importlib.import_module(candidate)
        except ModuleNotFoundError as exc:
            if exc.name is None or not candidate.startswith(exc.name):
                raise UserError(f"--task {name}: importing {candidate} failed: {exc}")
            continue
        if all(callable(getattr(module, f, None)) for f in CLI_FUNCTIONS):
            return module
    if module is None:
        raise UserError(f"unknown task {name!r}: {choices}")
    missing = [f for f in CLI_FUNCTIONS if not callable(getattr(module, f, None))]
    raise UserError(f"--task {name}: module {module.__name__} lacks {', '.join(missing)}; a task "
                    f"module needs {', '.join(CLI_FUNCTIONS)} (see README 'Adding a task')")


def _task_usages(kind: str) -> str:
    """Epilog of ``--help`` without ``--task``: where each task's flags are listed."""
    script = "train.py" if kind == "train" else "evaluate.py"
    return "task flags (with defaults): " + "; ".join(
        f"python {script} --task {name} --help" for name in sorted(TASKS))


def _parser(kind: str, doc: str, seed_help: str, with_task: bool) -> argparse.ArgumentParser:
    parser = OneLineParser(description=doc.strip().splitlines()[0],
                           epilog=None if with_task else _task_usages(kind))
    parser.add_argument("--task", required=True, help=f"one of {', '.join(sorted(TASKS))}, or "
                        "an importable module path (e.g. examples.ring)")
    parser.add_argument("--seed", type=int, default=0, help=seed_help)
    parser.add_argument("--force", action="store_true",
                        help="allow writing into the shipped data/ folder and replacing a "
                             "complete run (built beside it, swapped in at the end)")
    return parser


def _check(kind: str, cli, args: argparse.Namespace) -> None:
    """Every flag and path, before any compute (one-line UserError on the first problem)."""
    from fapl_jax import cli_checks as cc

    for flag in ("seeds", "num_updates", "pi0_epochs", "eval_seeds", "eval_batch"):
        cc.at_least(f"--{flag.replace('_', '-')}", getattr(args, flag, None), 1)
    cc.at_least("--chunk-updates", getattr(args, "chunk_updates", None), 0)
    cc.at_least("--max-train-samples", getattr(args, "max_train_samples", None), 0)
    for flag in ("train_logits", "test_logits"):
        cc.input_file(f"--{flag.replace('_', '-')}", getattr(args, flag, None))
    cc.output_dir("--out", args.out, args.force)
    if getattr(args, "plot", None) is not None:
        cc.output_dir("--plot", args.plot, args.force)
    if kind == "train":
        cc.complete_run("--out", args.out, args.force)
    else:
        cc.checkpoint_dir(args.checkpoints, args.task)
    hook = getattr(cli, f"check_{kind}_args", None)
    if hook is not None:
        hook(args)


def _train_staged(cli, args: argparse.Namespace) -> None:
    """Build the run beside --out and swap it in at the end: an interrupted or failed run
    leaves the previous one intact (and its partial work for the next attempt)."""
    from fapl_jax import artifacts

    out = args.final_out = args.out
    with artifacts.staged_folder(out) as work:
        args.out = str(work)
        cli.train(args)
    print(f"finished: the run is now in {out}")


def run_command(kind: str, doc: str, seed_help: str, argv: list[str] | None = None) -> int:
    """Shared main of train.py (kind "train") and evaluate.py (kind "evaluate").

    Parses ``--task`` first so the task can add its own flags, checks every flag and path
    before any compute, then runs the task's command. A UserError is printed as one line
    and gives exit status 2; Ctrl-C prints one line saying what was kept and gives 130.
    """
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--task")
    known, _ = pre.parse_known_args(argv)
    if kind == "evaluate" and known.task == "all":  # every task's tables (tasks/all_tasks.py)
        from tasks.all_tasks import main

        return main(argv)
    parser = _parser(kind, doc, seed_help, bool(known.task))
    args = None
    try:
        cli = load_task_cli(known.task) if known.task else None
        if cli is not None:
            if kind == "train":
                parser.add_argument("--seeds", type=int, default=3,
                                    help="training seeds, vmapped together")
                parser.add_argument("--resume", action="store_true",
                                    help="continue DQN from the training state an interrupted "
                                         "run kept (OUT's resume/<head>.msgpack)")
                parser.add_argument("--chunk-updates", type=int, default=0,
                                    help="DQN updates per jitted call (0: 1/50 of the run)")
            getattr(cli, f"add_{kind}_args")(parser)
        show_defaults(parser)
        args = parser.parse_args(argv)
        _check(kind, cli, args)
        if kind == "train":
            _train_staged(cli, args)
        else:
            getattr(cli, kind)(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # the training driver's TrainingStopped says what it kept
        print(_interrupted(kind, args, str(exc)), file=sys.stderr)
        return 130
    return 0


def _interrupted(kind: str, args: argparse.Namespace | None, kept: str = "") -> str:
    """The one line printed on Ctrl-C: what was kept, and how to go on."""
    from fapl_jax.artifacts import staging_dir

    out = getattr(args, "final_out", None)
    if kind != "train" or out is None:
        return "interrupted: nothing was written after the last message above"
    again = "rerun the same command" + (
        " with --resume" if hasattr(args, "resume") and not args.resume else "")
    state = "is unchanged" if Path(out).exists() else "was not created"
    return (f"interrupted: {kept + '; ' if kept else ''}{out} {state}; the finished parts "
            f"are kept in {staging_dir(out)}: {again} to continue from them")
