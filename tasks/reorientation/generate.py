"""Entry point: ``python -m tasks.reorientation.generate`` runs `tasks.reorientation.selfassess.generate`."""

import sys

from tasks.reorientation.selfassess.generate import main

if __name__ == "__main__":
    sys.exit(main())
