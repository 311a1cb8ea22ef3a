"""The ``rda`` console script's entry: :func:`rda.cli.main`, imported here so that a Ctrl-C
while it loads (~40 ms: argparse, python-can's CLI helpers, the errors) ends with status 130
and no traceback, as a Ctrl-C while the command's own modules load already does."""

from __future__ import annotations


def main() -> int:
    try:
        from rda.cli import main as cli_main
    except KeyboardInterrupt:
        return 130
    return cli_main()
