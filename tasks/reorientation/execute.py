"""Entry point: ``python -m tasks.reorientation.execute`` runs `tasks.reorientation.physics.cli`."""

import sys

from tasks.reorientation.physics.cli import main

if __name__ == "__main__":
    sys.exit(main())
