"""The command line every CAN node of this project shares (``rda gateway``, ``rda vehicle``,
``python -m gateway``, ``python -m vehicle_sim``): the parser whose usage errors are one line,
the dispatcher that turns the project's errors into one line and exit status 2, the common
options, the stats file, signal handling and the run-until-stopped wrapper."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import signal
import sys
import threading
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from types import FrameType
from typing import Any, NoReturn

from rda_base.errors import NO_ROOM_ERRNOS, ConfigError, RdaError, UsageError

CLOCKS = ("wall", "sync")


class ArgumentParser(argparse.ArgumentParser):
    """argparse, but a usage mistake is one line (with a pointer to --help), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def dispatch(
    parser: argparse.ArgumentParser,
    argv: Sequence[str] | None,
    prog: str,
    *,
    standalone: bool = False,
) -> int:
    """Parse, run ``args.func``, and turn the project's errors into one line and status 2.
    ``standalone``: ``prog`` names the command already (``python -m gateway``)."""
    args, extra = parser.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    if getattr(args, "command", None) and not standalone:
        prog = f"{prog} {args.command}"
    one_line_warnings(prog)
    if extra and not getattr(args, "accepts_any_arguments", False):
        hint = " (--debug goes before the command: rda --debug COMMAND ...)" * ("--debug" in extra)
        parser.exit(
            2,
            f"{prog}: error: unrecognized arguments: {' '.join(extra)}{hint} "
            f"(see '{prog} --help')\n",
        )
    try:
        return int(args.func(args) or 0)
    except RdaError as exc:
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # e.g. `rda report LOG | head`: the reader has gone, not an error
        sys.stderr.close()
        return 0
    except OSError as exc:
        if exc.errno not in NO_ROOM_ERRNOS:  # anything else may be a bug: its traceback
            raise
        if getattr(args, "debug", False):
            traceback.print_exc()
        where = f": {exc.filename}" if exc.filename else ""
        print(f"{prog}: error: cannot write an output{where}: {exc.strerror}", file=sys.stderr)
        return 2




def add_stats_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--stats-json",
        type=Path,
        metavar="PATH",
        default=None,
        help="on exit, write the node's counters (frames sent/received per ID, E2E results, "
        "...) to PATH as JSON",
    )


def add_debug_argument(parser: argparse.ArgumentParser) -> None:
    # SUPPRESS: `rda --debug gateway` must not be reset to False by the subcommand's default.
    parser.add_argument(
        "--debug", action="store_true", default=argparse.SUPPRESS, help="show tracebacks"
    )


def one_line_warnings(prog: str) -> None:
    """Show warnings (e.g. the SecOC development key's) as one line: ``PROG: warning: ...``."""

    def show(message: Warning | str, category: type[Warning], filename: str, lineno: int,
             file: Any = None, line: str | None = None) -> None:  # fmt: skip
        print(f"{prog}: warning: {message}", file=sys.stderr if file is None else file)

    warnings.showwarning = show


def add_node_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every node has after its own: ``--stats-json``, ``--debug`` and
    python-can's bus options (``--interface/--channel/--bitrate/...``)."""
    from busnode.bus import add_bus_arguments

    add_stats_argument(parser)
    add_debug_argument(parser)
    add_bus_arguments(parser, group_title="CAN bus (python-can's options)")


def add_stall_argument(parser: argparse.ArgumentParser, flag: str, help_text: str) -> None:
    """A repeatable ``FLAG START-END``: a window of an injected gateway stall, in simulated
    seconds (``rda gateway --stall``, ``rda vehicle --gateway-stall``; the lock step's
    :class:`dbc.lockstep.Stalls`)."""
    parser.add_argument(
        flag, type=parse_stall, action="append", default=[], metavar="START-END", help=help_text
    )


def parse_stall(text: str) -> tuple[float, float]:
    """``START-END`` [s] -> ``(START, END)``, with ``0 <= START < END``."""

    start, dash, end = text.partition("-")
    try:
        window = (float(start), float(end))
    except ValueError:
        window = (math.nan, math.nan)
    if not (dash and all(map(math.isfinite, window)) and 0 <= window[0] < window[1]):
        raise argparse.ArgumentTypeError(
            f"expected START-END in simulated seconds with 0 <= START < END (say 6.0-6.3), "
            f"but got {text!r}"
        )
    return window


def check_stalls(stalls: Sequence[tuple[float, float]], clock: str, flag: str) -> None:
    if stalls and clock != "sync":
        raise UsageError(f"{flag} needs --clock sync (its window is in simulated time)")


#: the longest ``--duration`` [s]: 1e7 s, 116 days
MAX_DURATION_S = 1e7


def check_duration(duration_s: float | None) -> None:
    """A run's ``--duration``: a finite time above 0 (``inf`` overflowed into a traceback;
    a run without end is one without ``--duration``, where the node takes one)."""
    if duration_s is not None and not 0 < duration_s <= MAX_DURATION_S:  # also inf and nan
        raise UsageError(f"expected --duration in (0, {MAX_DURATION_S:g}] s, got {duration_s:g}")


def check_seconds(option: str, value_s: float, *, zero: bool = False) -> None:
    """``option`` a finite time above 0 s (or at 0, if ``zero``): ``inf`` overflowed into
    tracebacks in the waits it sets."""
    above = value_s >= 0 if zero else value_s > 0
    if not (above and math.isfinite(value_s)):
        relation = ">=" if zero else ">"
        raise ConfigError(f"expected {option} {relation} 0 s and finite, but got {value_s:g}")


def check_writable_file(option: str, path: Path, *, make_folders: bool = False) -> None:
    """UsageError unless ``option``'s ``path`` is a file that can be written: not a folder,
    under folders (made if ``make_folders``, else they must exist), none of them a file. The
    file itself is left as it was. ``rda``'s outputs and a node's ``--stats-json`` alike."""
    if path.is_dir():
        raise UsageError(f"{option} {path}: expected a file, but it is a folder")
    blocking = next((p for p in path.parents if p.exists() and not p.is_dir()), None)
    if blocking is not None:  # mkdir would say "File exists"
        raise UsageError(f"{option} {path}: cannot write it: {blocking} is a file, not a folder")
    if not make_folders and not path.parent.is_dir():
        raise UsageError(f"{option}: folder {path.parent} does not exist")
    existed = path.exists()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("ab"):  # appends nothing: only proves the file can be written
            pass
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write it: {exc.strerror or exc}") from exc
    if not existed:
        path.unlink()


def check_stats_path(path: Path | None) -> None:
    """``--stats-json``, before the run (it was found unwritable only after it)."""
    if path is not None:
        check_writable_file("--stats-json", path)


def write_stats(path: Path | None, stats: dict[str, Any]) -> None:
    if path is None:
        return
    try:
        path.write_text(json.dumps(stats, indent=1) + "\n")
    except OSError as exc:
        raise UsageError(f"cannot write --stats-json {path}: {exc.strerror or exc}") from exc


@contextlib.contextmanager
def stop_on_signals(
    stop: threading.Event, signals: Sequence[signal.Signals] = (signal.SIGINT, signal.SIGTERM)
) -> Iterator[None]:
    """``signals`` set ``stop`` while inside, instead of raising or ending the process (a node
    then shuts down cleanly; ``rda campaign`` stops its pool at a point of its choosing).

    Only the main thread can install handlers; elsewhere this does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in signals}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


def standalone_main(
    prog: str,
    description: str,
    configure_parser: Callable[[argparse.ArgumentParser], None],
    argv: Sequence[str] | None = None,
) -> int:
    """``python -m PACKAGE``: the subcommand's own parser, with ``rda``'s error handling."""
    parser = ArgumentParser(
        prog=prog, description=description, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    configure_parser(parser)
    return dispatch(parser, argv, prog, standalone=True)


def run_node(
    prog: str,
    args: argparse.Namespace,
    receive_ids: Sequence[int],
    make_node: Callable[[Any], Any],
    describe: Callable[[dict[str, Any]], str],
) -> int:
    """Open the bus, run the node ``make_node(bus)`` until it finishes or SIGINT/SIGTERM, shut
    the bus down, write and summarise its stats. Exit status 1 if the bus was lost or the
    node could not go on, else 0."""
    from busnode.bus import open_bus, shutdown_bus

    bus = open_bus(args, receive_ids=receive_ids)
    try:
        node = make_node(bus)
        stop = threading.Event()
        with stop_on_signals(stop):
            node.run(stop)
    finally:
        shutdown_bus(bus)
    stats: dict[str, Any] = node.stats()
    write_stats(args.stats_json, stats)
    print(f"{prog}: {describe(stats)}", file=sys.stderr)
    problem = f"CAN bus lost: {node.bus_lost}" if node.bus_lost is not None else None
    problem = problem or getattr(node, "failure", None)
    if problem:
        print(f"{prog}: error: {problem}", file=sys.stderr)
        return 1
    return 0
