"""The ``rda`` command: one console script, one module per subcommand.

Each module in :mod:`rda.commands` has ``add_subparser(subparsers)``, which registers its
parser and sets ``func`` to a callable ``(argparse.Namespace) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from busnode.cli import ArgumentParser, dispatch

#: subcommand modules, in the order ``rda --help`` lists them
COMMANDS = (
    "simulate", "campaign", "design", "vehicle", "gateway", "run", "replay", "report", "bench",
    "hil",
)  # fmt: skip


def _version() -> str:
    """The installed distribution's version (a checkout run without installing: unknown)."""
    from importlib import metadata

    try:
        return metadata.version("rda-gateway")
    except metadata.PackageNotFoundError:
        return "(not installed)"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``rda`` parser. ``only``: build that subcommand's parser in full and the others as
    one-line entries (their modules' ``HELP``), so ``rda gateway`` does not pay for the other
    subcommands' imports; None: build every one (what the tests inspect)."""
    parser = ArgumentParser(
        prog="rda",
        description=(
            "Road-departure avoidance: a CAN gateway running the Driver Decision Estimator and a "
            "robust controller (Alirezaei et al., IFAC 2011; by default a speed-scheduled "
            "lead-lag certified for the camera's latency, or the H-infinity designs), a vehicle "
            "simulator, and the tools to design, simulate, run, log and replay them."
        ),
        epilog=(
            "environment: RDA_SECOC_KEY or RDA_SECOC_KEY_FILE, the SecOC key (else the public "
            "development key, with a warning); RDA_COMPILED=0 runs the node modules from their "
            "sources instead of the mypyc build that 'make compiled' leaves in build/mypyc "
            "(used only while it matches them); RDA_ZYGOTE=0 starts every node process fresh "
            "instead of forking it from a preloaded one."
        ),
    )
    parser.add_argument("--debug", action="store_true", help="show a full traceback on errors")
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"rda.commands.{name}")
        except ImportError as exc:  # an optional dependency is missing: the rest keep working
            p = sub.add_parser(name, help=f"(unavailable: {exc})")
            p.set_defaults(func=_unavailable(name, exc), accepts_any_arguments=True)
            continue
        if only is None or name == only:
            module.add_subparser(sub)
        else:
            sub.add_parser(name, help=module.HELP)
    return parser


def _command_of(argv: Sequence[str]) -> str:
    """The subcommand ``argv`` names ("" for none: ``rda --help``)."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg
    return ""


def _unavailable(name: str, exc: Exception):  # type: ignore[no-untyped-def]
    def run(_: argparse.Namespace) -> int:
        print(f"rda {name}: unavailable: {exc}", file=sys.stderr)
        return 2

    return run


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    try:
        parser = build_parser(only=_command_of(args))  # imports the command's modules
    except KeyboardInterrupt:  # Ctrl-C while they load: as during the command, no traceback
        return 130
    return dispatch(parser, args, "rda")


if __name__ == "__main__":
    sys.exit(main())
