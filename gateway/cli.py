"""``rda gateway`` (also ``python -m gateway``): run the RDA gateway node on a CAN bus."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from busnode.cli import (
    CLOCKS,
    add_node_arguments,
    add_stall_argument,
    check_duration,
    check_stalls,
    check_stats_path,
    run_node,
    standalone_main,
)

DESCRIPTION = """\
Run the road-departure avoidance gateway (Alirezaei et al., IFAC 2011) as a CAN node. It reads
SteeringAngle, CameraLane, VehicleSpeed and ActuatorStatus (E2E-checked, with timeouts of 3 DBC
cycle times), runs the Driver Decision Estimator and the robust controller (a bank scheduled on
speed) every 10 ms, and sends GatewayCorrection every cycle and GatewayStatus every 10th. A
stale or invalid input makes it DEGRADED: the correction fades to zero at the rate limit. With
--clock wall, more than 20 of the last 100 cycles skipped (missed deadlines) is an internal
fault: FAULT until they have left the window, then a restart through INIT (--deadline-fault).

--clock wall runs on the monotonic clock. --clock sync runs one cycle per SimSync frame of
`rda vehicle --clock sync` (lock step, simulation time) and announces itself with GatewayStatus
until the first sync. SIGINT/SIGTERM stop it cleanly: a last zero correction and a status with
mode OFF. Exit status: 0 after a clean stop, 1 if the bus was lost, 2 on a usage error.

The bus comes from --interface/--channel/--bitrate, else python-can's configuration
(CAN_INTERFACE, CAN_CHANNEL, ~/.canrc, ...).
"""


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the gateway's options to ``parser`` (``rda gateway`` and ``python -m gateway``)."""
    from gateway.control_law import Method

    parser.add_argument(
        "--clock",
        choices=CLOCKS,
        default="wall",
        help="wall: real time on the monotonic clock (default); sync: one cycle per SimSync "
        "from `rda vehicle --clock sync`",
    )
    parser.add_argument(
        "--method",
        choices=[m.value for m in Method],
        default="proposed",
        help="proposed: DDE (Fig. 5, default); direct (Fig. 4); indirect (Fig. 3); "
        "none: never correct",
    )
    parser.add_argument(
        "--controller",
        type=Path,
        metavar="PATH.json",
        default=None,
        help="controller bank (`rda design --bank`) or one exported band, or a packaged "
        "bank's name: leadlag (the default), hinf-2026",
    )
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        default=None,
        help="stop after S seconds of node time (simulation time with --clock sync); "
        "default: run until SIGINT/SIGTERM",
    )
    parser.add_argument(
        "--secoc-key-file",
        type=Path,
        metavar="PATH",
        default=None,
        help="the AES-128 key that authenticates GatewayCorrection (SecOC; 32 hex digits); "
        "default: $RDA_SECOC_KEY, else the file $RDA_SECOC_KEY_FILE, else the built-in "
        "development key (with a warning)",
    )
    parser.add_argument(
        "--freshness-file",
        type=Path,
        metavar="PATH",
        default=None,
        help="keep the SecOC freshness counter in PATH, so a restarted gateway resumes above "
        "every value it sent and the actuator accepts it (default: start at 0)",
    )
    add_deadline_fault_argument(parser)
    add_stall_argument(
        parser,
        "--stall",
        "--clock sync: stall over this window of simulated time, as a process stopped and "
        "continued: read and answer nothing, then take what queued; the deadline supervision "
        "counts the skipped cycles (fault injection: `rda run --inject gateway-stall`). "
        "Repeatable",
    )
    add_node_arguments(parser)
    parser.set_defaults(func=run, command="gateway")


def add_deadline_fault_argument(parser: argparse.ArgumentParser) -> None:
    """``--deadline-fault M/W`` (``rda gateway`` and ``rda run``)."""
    parser.add_argument(
        "--deadline-fault",
        type=parse_deadline_fault,
        metavar="M/W",
        default=None,
        help="more than M of the last W cycles skipped (--clock wall: missed deadlines; "
        "--clock sync: an injected stall) is the gateway's internal fault (FAULT until they "
        "leave the window; default 20/100: one stall of up to 200 ms is none)",
    )


def parse_deadline_fault(text: str) -> tuple[int, int]:
    """``M/W`` -> (M, W), checked as :class:`gateway.deadlines.DeadlineMonitor` checks them."""
    from gateway.deadlines import MAX_WINDOW_CYCLES, DeadlineMonitor

    m, _, w = text.partition("/")
    try:
        max_missed, window = int(m), int(w)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected M/W, two whole numbers (say 20/100), but got {text!r}"
        ) from None
    try:
        DeadlineMonitor(window, max_missed)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 0 <= M < W <= {MAX_WINDOW_CYCLES}, but got {text!r}"
        ) from None
    return max_missed, window


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec
    from gateway.node import GatewayNode, build_gateway, checked_bank, gateway_receive_ids

    check_duration(args.duration)
    check_stats_path(args.stats_json)
    check_stalls(args.stall, args.clock, "--stall")
    codec = Codec.default()
    checked_bank(codec, args.controller)  # before the bus is opened

    def make_node(bus: Any) -> GatewayNode:
        return build_gateway(
            bus, codec, method=args.method, controller=args.controller,
            clock_mode=args.clock, duration_s=args.duration,
            key_file=args.secoc_key_file, freshness_file=args.freshness_file,
            deadline_fault=args.deadline_fault, stalls=args.stall,
        )  # fmt: skip

    def describe(stats: dict[str, Any]) -> str:
        modes = {k: v for k, v in stats["mode_cycles"].items() if v}
        return (
            f"{stats['cycles']} cycles, modes {modes}, overruns {stats['overruns']} "
            f"({stats['deadlines']['fault_cycles']} cycles in deadline fault), sent {stats['sent']}"
        )

    return run_node("rda gateway", args, gateway_receive_ids(codec), make_node, describe)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m gateway``."""
    return standalone_main("python -m gateway", DESCRIPTION, configure, argv)
