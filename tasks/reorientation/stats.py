"""Entry point: ``python -m tasks.reorientation.stats`` runs `tasks.reorientation.selfassess.stats`."""

import sys

from tasks.reorientation.entry import run

if __name__ == "__main__":
    sys.exit(run("stats", "tasks.reorientation.selfassess.stats", "tables"))
