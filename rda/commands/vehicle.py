"""``rda vehicle`` (also ``python -m vehicle_sim``): run the simulated car as a CAN node."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from rda.commands.node_common import (
    CLOCKS,
    add_debug_argument,
    add_stats_argument,
    check_duration,
    check_stats_path,
    run_node,
    standalone_main,
)
from rda.errors import UsageError

DESCRIPTION = """\
Run the vehicle simulator (Table 1 car, 1 kHz plant, a driver scenario, camera, actuator) as a
CAN node. Every 10 ms it sends SteeringAngle and ActuatorStatus, every 20 ms VehicleSpeed, every
camera frame (25 Hz) CameraLane, and SimTruth (ground truth, for logs only) every period; it
applies the gateway's GatewayCorrection if its E2E check passes and it is active. The actuator
zeroes the correction by itself when valid commands stop (--actuator-timeout).

--clock sync: lock step with `rda gateway --clock sync`. It waits for the gateway (its
GatewayStatus) before cycle 0, then per cycle sends its frames and SimSync(k) and waits up to
--sync-timeout for the correction. --clock wall: real time at 10 ms, applying the latest valid
correction. The run stops after the scenario (or --duration). Exit status: 0 when the run
completed, 1 if the bus was lost or no gateway answered, 2 on a usage error.

The bus comes from --interface/--channel/--bitrate, else python-can's configuration
(CAN_INTERFACE, CAN_CHANNEL, ~/.canrc, ...).
"""


def add_subparser(sub: Any) -> None:
    parser = sub.add_parser(
        "vehicle",
        help="run the vehicle simulator node on a CAN bus",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    configure(parser)


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the vehicle node's options (``rda vehicle`` and ``python -m vehicle_sim``)."""
    from rda.commands.simulate import add_sensor_argument
    from rda.transport import add_bus_arguments
    from vehicle_sim.actuator import ActuatorConfig
    from vehicle_sim.scenarios import SCENARIOS

    actuator = ActuatorConfig()
    parser.add_argument(
        "--scenario",
        default="fig10",
        metavar="NAME",
        help=f"driver and road scenario: {', '.join(SCENARIOS)} (default: %(default)s)",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a true-plant parameter (Table 1 names: m, Iz, Cf, Cr, a, b, u, x_la); "
        "repeatable. The gateway keeps its nominal model.",
    )
    parser.add_argument(
        "--plant",
        choices=("linear", "nonlinear"),
        default="linear",
        help="truth plant model (default: %(default)s)",
    )
    parser.add_argument(
        "--clock",
        choices=CLOCKS,
        default="wall",
        help="wall: real time (default); sync: lock step with `rda gateway --clock sync`",
    )
    parser.add_argument(
        "--duration",
        type=float,
        metavar="S",
        default=None,
        help="simulated seconds to run (default: the scenario's duration)",
    )
    parser.add_argument(
        "--sync-timeout",
        type=float,
        metavar="S",
        default=1.0,
        help="--clock sync: wall seconds to wait for each cycle's correction before advancing "
        "without one (default: %(default)s)",
    )
    parser.add_argument(
        "--gateway-wait",
        type=float,
        metavar="S",
        default=10.0,
        help="--clock sync: wall seconds to wait for the gateway before cycle 0; 0: do not "
        "wait (default: %(default)s)",
    )
    add_sensor_argument(parser)
    parser.add_argument(
        "--actuator-latency-periods",
        type=int,
        metavar="N",
        default=None,
        help="command-to-wheel delay of the actuator, in 10 ms periods (default: the chain's "
        "actuator_latency_s, see --sensor)",
    )
    parser.add_argument(
        "--actuator-timeout",
        type=float,
        metavar="S",
        default=actuator.timeout_s,
        help="the actuator zeroes the correction after S seconds without a valid command "
        "(default: %(default)s)",
    )
    add_stats_argument(parser)
    add_debug_argument(parser)
    add_bus_arguments(parser, group_title="CAN bus (python-can's options)")
    parser.set_defaults(func=run, command="vehicle")


def parse_params(items: Sequence[str]) -> dict[str, float]:
    """``["m=1400", "u=30"]`` -> ``{"m": 1400.0, "u": 30.0}``."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not name.strip() or not math.isfinite(value):
            raise UsageError(f"expected --param NAME=VALUE with a finite number, but got {item!r}")
        out[name.strip()] = value
    return out


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec, GatewayCorrection
    from gateway.clock import MonotonicClock
    from vehicle_sim.actuator import ActuatorConfig
    from vehicle_sim.node import VehicleNode, vehicle_receive_ids
    from vehicle_sim.params import NOMINAL
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.sensors import parse_sensor, periods
    from vehicle_sim.simulator import VehicleSimulator

    check_duration(args.duration)
    check_stats_path(args.stats_json)
    if not args.sync_timeout > 0:
        raise UsageError(f"expected --sync-timeout > 0 s, but got {args.sync_timeout:g}")
    if not args.gateway_wait >= 0:
        raise UsageError(f"expected --gateway-wait >= 0 s, but got {args.gateway_wait:g}")
    if args.actuator_latency_periods is not None and args.actuator_latency_periods < 0:
        raise UsageError(
            f"expected --actuator-latency-periods >= 0, but got {args.actuator_latency_periods}"
        )
    if not args.actuator_timeout > 0:
        raise UsageError(f"expected --actuator-timeout > 0 s, but got {args.actuator_timeout:g}")
    scenario = get_scenario(args.scenario)
    params = NOMINAL.with_overrides(parse_params(args.param))
    chain = parse_sensor(args.sensor)
    codec = Codec.default()
    dt_s = codec.cycle_time_s(GatewayCorrection)
    latency = (
        periods(chain.actuator_latency_s, dt_s, "actuator_latency_s")
        if args.actuator_latency_periods is None
        else args.actuator_latency_periods
    )
    actuator = ActuatorConfig(
        max_angle_rad=chain.actuator_max_angle_rad,
        max_rate_rad_s=chain.actuator_max_rate_rad_s,
        latency_periods=latency,
        timeout_s=args.actuator_timeout,
    )
    sim = VehicleSimulator(
        scenario, params, dt_s, plant=args.plant, actuator=actuator, sensors=chain
    )

    def make_node(bus: Any) -> VehicleNode:
        return VehicleNode(
            bus,
            codec,
            sim,
            MonotonicClock(),
            clock_mode=args.clock,
            duration_s=args.duration,
            sync_timeout_s=args.sync_timeout,
            gateway_wait_s=args.gateway_wait,
        )

    def describe(stats: dict[str, Any]) -> str:
        return (
            f"{scenario.name}, {stats['cycles']}/{stats['steps_planned']} cycles, sync timeouts "
            f"{stats['sync_timeouts']}, commands applied {stats['commands_applied']}, "
            f"sent {stats['sent']}"
        )

    return run_node("rda vehicle", args, vehicle_receive_ids(codec), make_node, describe)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vehicle_sim``."""
    return standalone_main("python -m vehicle_sim", DESCRIPTION, configure, argv)
