"""``rda gateway``: the gateway node's own command line (:mod:`gateway.cli`), as a subcommand."""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(sub: Any) -> None:
    from gateway import cli

    parser = sub.add_parser(
        "gateway",
        help="run the RDA gateway node on a CAN bus",
        description=cli.DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cli.configure(parser)
