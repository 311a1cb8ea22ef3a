"""``python -m gateway``: the same node and options as ``rda gateway``."""

import sys

from rda.commands.gateway import main

if __name__ == "__main__":
    sys.exit(main())
