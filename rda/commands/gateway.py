"""``rda gateway``: the gateway node's own command line (:mod:`gateway.cli`)."""

from __future__ import annotations

from typing import Any

HELP = "run the RDA gateway node on a CAN bus"


def add_subparser(sub: Any) -> None:
    from gateway import cli
    from rda.commands import add_node_subparser

    add_node_subparser(sub, "gateway", HELP, cli)
