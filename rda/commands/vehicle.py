"""``rda vehicle``: the vehicle_sim node's own command line (:mod:`vehicle_sim.cli`)."""

from __future__ import annotations

import argparse
from typing import Any


def add_subparser(sub: Any) -> None:
    from vehicle_sim import cli

    parser = sub.add_parser(
        "vehicle",
        help="run the vehicle simulator node on a CAN bus",
        description=cli.DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    cli.configure(parser)
