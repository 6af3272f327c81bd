"""Entry point: ``python -m tasks.reorientation.stats`` runs `tasks.reorientation.selfassess.stats`."""

import sys

from tasks.reorientation.selfassess.stats import main

if __name__ == "__main__":
    sys.exit(main())
