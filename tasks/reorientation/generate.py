"""Entry point: ``python -m tasks.reorientation.generate`` runs `tasks.reorientation.selfassess.generate`."""

import sys

from tasks.reorientation.entry import run

if __name__ == "__main__":
    sys.exit(run("generate", "tasks.reorientation.selfassess.generate", "tables"))
