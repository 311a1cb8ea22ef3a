"""``rda vehicle``: the vehicle_sim node's own command line (:mod:`vehicle_sim.cli`)."""

from __future__ import annotations

from typing import Any

HELP = "run the vehicle simulator node on a CAN bus"


def add_subparser(sub: Any) -> None:
    from rda.commands import add_node_subparser
    from vehicle_sim import cli

    add_node_subparser(sub, "vehicle", HELP, cli)
