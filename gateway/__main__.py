"""``python -m gateway``: the same node and options as ``rda gateway``."""

import sys

from gateway.cli import main

if __name__ == "__main__":
    sys.exit(main())
