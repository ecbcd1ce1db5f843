"""`python -m synjax.teleop` (see `synjax.teleop`)."""

import sys

from synjax.teleop.cli import main

if __name__ == "__main__":
    sys.exit(main())
