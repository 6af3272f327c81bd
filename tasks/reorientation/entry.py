"""The ``python -m tasks.reorientation.<command>`` entry points: a missing package of an optional
extra is one line naming it and the install command (exit 2), not a traceback."""

from __future__ import annotations

import importlib
import sys

OURS = ("tasks", "fapl_jax")


def run(command: str, module: str, extras: str) -> int:
    """``python -m tasks.reorientation.<command>``: import ``module`` and return its ``main()``; a
    third-party ModuleNotFoundError (at import or inside ``main``) prints one line with the
    ``pip install -e ".[extras]" -c requirements.lock`` that brings the package."""
    try:
        return importlib.import_module(module).main()
    except ModuleNotFoundError as exc:
        if not exc.name or exc.name.split(".")[0] in OURS:
            raise
        print(f"error: python -m tasks.reorientation.{command} needs {exc.name.split('.')[0]} (the [{extras}] "
              f"extra): pip install -e \".[{extras}]\" -c requirements.lock", file=sys.stderr)
        return 2
