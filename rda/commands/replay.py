"""``rda replay LOG``: re-run the gateway on a logged lock-step run and check bit-exactness."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rda.choices import method_names


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help="feed a logged run's inputs through the gateway; check outputs are bit-exact",
        description=(
            "Feed the input frames of a lock-step log (rda run --clock sync, or candump -L of "
            "one) through the gateway's own logic, and compare every GatewayCorrection and "
            "GatewayStatus it produces, byte for byte, with the logged ones. Prints each "
            "mismatch; exits 1 if there is any."
        ),
    )
    p.add_argument("log", type=Path, help="the log file (candump .log, .asc, .blf, ...)")
    p.add_argument(
        "--method",
        choices=method_names(),
        default="proposed",
        help="the method the logged gateway ran (default proposed)",
    )
    p.add_argument("--controller", type=Path, help="controller JSON (default: packaged bank)")
    p.add_argument("--dbc", type=Path, help="DBC file (default: the packaged dbc/rda.dbc)")
    p.add_argument("--max-report", type=int, default=10, help="mismatches to print (default 10)")
    p.set_defaults(func=run)


def _fmt(codec: Any, msg: Any) -> str:
    if msg is None:
        return "(none)"
    dec = codec.decode(msg)
    what = dec.frame if dec is not None else "?"
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()} {what}"


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec, load_database
    from gateway.control_law import Method
    from gateway.controller import load_bank
    from rda.logs import read_log
    from rda.replay import replay

    codec = Codec(load_database(args.dbc)) if args.dbc else Codec.default()
    frames = read_log(args.log)
    result = replay(frames, codec, load_bank(args.controller), Method(args.method))
    for mm in result.mismatches[: args.max_report]:
        print(f"mismatch #{mm.index} (cycle {mm.cycle}):")
        print(f"  logged:   {_fmt(codec, mm.expected)}")
        print(f"  replayed: {_fmt(codec, mm.produced)}")
    if len(result.mismatches) > args.max_report:
        print(f"... and {len(result.mismatches) - args.max_report} more mismatches")
    verdict = "bit-exact" if result.ok else f"{len(result.mismatches)} MISMATCHES"
    print(
        f"replayed {result.cycles} gateway cycles; compared {result.compared} gateway frames: "
        f"{verdict}"
    )
    return 0 if result.ok else 1
