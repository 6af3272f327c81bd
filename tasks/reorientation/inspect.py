"""Entry point: ``python -m tasks.reorientation.inspect`` runs `tasks.reorientation.selfassess.inspect`."""

import sys

from tasks.reorientation.selfassess.inspect import main

if __name__ == "__main__":
    sys.exit(main())
