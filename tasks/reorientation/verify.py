"""Entry point: ``python -m tasks.reorientation.verify`` runs `tasks.reorientation.selfassess.verify`."""

import sys

from tasks.reorientation.selfassess.verify import main

if __name__ == "__main__":
    sys.exit(main())
