"""Entry point: ``python -m tasks.reorientation.verify`` runs `tasks.reorientation.selfassess.verify`."""

import sys

from tasks.reorientation.entry import run

if __name__ == "__main__":
    sys.exit(run("verify", "tasks.reorientation.selfassess.verify", "tables"))
