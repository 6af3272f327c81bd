"""Entry point: ``python -m tasks.reorientation.inspect`` runs `tasks.reorientation.selfassess.inspect`."""

import sys

from tasks.reorientation.entry import run

if __name__ == "__main__":
    sys.exit(run("inspect", "tasks.reorientation.selfassess.inspect", "tables"))
