"""Train a task's pi0 (where the task has one to train) and its failure-aware policies.

    python train.py --task classification [--seed S] [--seeds N] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys

from fapl_jax.errors import UserError
from tasks import TASKS, load_task_cli


def main(argv: list[str] | None = None) -> int:
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--task")
    known, _ = pre.parse_known_args(argv)
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--task", required=True, help=f"one of {', '.join(sorted(TASKS))}")
    parser.add_argument("--seed", type=int, default=0, help="base PRNG seed")
    parser.add_argument("--seeds", type=int, default=3, help="training seeds, vmapped together")
    try:
        cli = load_task_cli(known.task) if known.task else None
        if cli is not None:
            cli.add_train_args(parser)
        args = parser.parse_args(argv)
        cli.train(args)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
