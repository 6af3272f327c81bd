"""The ``python -m tasks.reorientation.<command>`` entry points: a missing package of an optional
extra is one line naming it and the install command (exit 2), not a traceback."""

from __future__ import annotations

import importlib
import sys

OURS = ("tasks", "fapl_jax")


def missing_extra(command: str, package: str, extras: str) -> str:
    """The one-line message (without ``error: ``) for ``package`` of the ``[extras]`` extra missing."""
    return (f"python -m tasks.reorientation.{command} needs {package} (the [{extras}] extra): "
            f"pip install -e \".[{extras}]\" -c requirements.lock")


def run(command: str, module: str, extras: str) -> int:
    """``python -m tasks.reorientation.<command>``: import ``module`` and return its ``main()``; a
    third-party ModuleNotFoundError (at import or inside ``main``) prints one line with the
    ``pip install -e ".[extras]" -c requirements.lock`` that brings the package."""
    try:
        return importlib.import_module(module).main()
    except ModuleNotFoundError as exc:
        if not exc.name or exc.name.split(".")[0] in OURS:
            raise
        print(f"error: {missing_extra(command, exc.name.split('.')[0], extras)}", file=sys.stderr)
        return 2
