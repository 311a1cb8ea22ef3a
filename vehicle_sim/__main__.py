"""``python -m vehicle_sim``: the same node and options as ``rda vehicle``."""

import sys

from vehicle_sim.cli import main

if __name__ == "__main__":
    sys.exit(main())
