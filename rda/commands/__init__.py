"""One module per ``rda`` subcommand, each with ``add_subparser(subparsers)``."""

from __future__ import annotations

import argparse
from types import ModuleType
from typing import Any


def add_node_subparser(sub: Any, name: str, help_text: str, cli: ModuleType) -> None:
    """Register a node's own command line (``gateway.cli``, ``vehicle_sim.cli``) as
    ``rda NAME``: the same options and description as ``python -m PACKAGE``."""
    parser = sub.add_parser(
        name,
        help=help_text,
        description=cli.DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cli.configure(parser)
