"""``python -m tools.hil``: the same runner and options as ``rda hil``, from a checkout."""

import sys

from tools.hil.cli import main

if __name__ == "__main__":
    sys.exit(main())
