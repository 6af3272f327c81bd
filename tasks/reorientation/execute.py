"""Entry point: ``python -m tasks.reorientation.execute`` runs `tasks.reorientation.physics.cli`."""

import sys

from tasks.reorientation.entry import run

if __name__ == "__main__":
    sys.exit(run("execute", "tasks.reorientation.physics.cli", "tables,sim"))
