"""``rda hil``: the HIL tier, from a checkout of the project.

The runner and its VM provisioner live in the checkout's ``tools/hil`` (they never ship in
the wheel: they install system packages and boot a kernel). From inside a checkout this
subcommand is that runner; anywhere else it says so in one line and exits 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from pathlib import Path
from typing import Any

HELP = "run the HIL tests on a real SocketCAN vcan0 (in a VM when the host has none)"


def find_checkout(start: Path) -> Path | None:
    """The project checkout that holds ``start``: a folder with ``tools/hil/cli.py`` and
    ``tests/hil``."""
    for folder in (start, *start.parents):
        if (folder / "tools" / "hil" / "cli.py").is_file() and (folder / "tests" / "hil").is_dir():
            return folder
    return None


def add_subparser(sub: Any) -> None:
    root = find_checkout(Path.cwd().resolve())
    if root is None:
        parser = sub.add_parser(
            "hil",
            help=f"{HELP} (from a checkout)",
            description=f"{HELP}. It runs from a checkout of the project, whose tools/hil and "
            "tests/hil it needs (they are not in the wheel): cd into one and run `rda hil` or "
            "`make hil` there; its --help lists the options.",
        )
        parser.set_defaults(func=_not_in_checkout, accepts_any_arguments=True)
        return
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    importlib.import_module("tools.hil.cli").add_subparser(sub)


def _not_in_checkout(_: argparse.Namespace) -> int:
    print(
        "rda hil: error: the HIL tier runs from a checkout of the project (tools/hil, "
        "tests/hil); cd into one and run `rda hil` or `make hil` there",
        file=sys.stderr,
    )
    return 2
