"""``rda vehicle`` (also ``python -m vehicle_sim``): run the simulated car as a CAN node."""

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
    check_seconds,
    check_stalls,
    check_stats_path,
    run_node,
    standalone_main,
)
from rda_base.errors import ConfigError
from timing import GATEWAY_PERIOD_S

DESCRIPTION = """\
Run the vehicle simulator (Table 1 car, 1 kHz plant, a driver scenario, camera, actuator) as a
CAN node. Every 10 ms it sends SteeringAngle and ActuatorStatus, every 20 ms VehicleSpeed, every
camera frame (25 Hz) CameraLane, and SimTruth (ground truth, for logs only) every period; it
applies the gateway's GatewayCorrection if its E2E check passes and it is active. The actuator
zeroes the correction by itself when valid commands stop (--actuator-timeout).

--clock sync: lock step with `rda gateway --clock sync`. It waits for the gateway (its
GatewayStatus) before cycle 0, then per cycle sends its frames and SimSync(k) and waits up to
--sync-timeout for the correction. --clock wall: real time at 10 ms, applying the latest valid
correction. The run stops after the scenario (or --duration), or on SIGINT/SIGTERM (a clean
stop: its summary says how many cycles ran). Exit status: 0 when the run completed or was
stopped so, 1 if the bus was lost or no gateway answered, 2 on a usage error.

The bus comes from --interface/--channel/--bitrate, else python-can's configuration
(CAN_INTERFACE, CAN_CHANNEL, ~/.canrc, ...).
"""


def configure(parser: argparse.ArgumentParser) -> None:
    """Add the vehicle node's options (``rda vehicle`` and ``python -m vehicle_sim``)."""
    from vehicle_sim.actuator import ActuatorConfig
    from vehicle_sim.faults import SENSOR_KINDS
    from vehicle_sim.scenarios import SCENARIOS
    from vehicle_sim.sensors import add_sensor_argument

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
    parser.add_argument(
        "--secoc-key-file",
        type=Path,
        metavar="PATH",
        default=None,
        help="the AES-128 key the actuator verifies GatewayCorrection with (SecOC; 32 hex "
        "digits); default: $RDA_SECOC_KEY, else the file $RDA_SECOC_KEY_FILE, else the "
        "built-in development key (with a warning)",
    )
    parser.add_argument(
        "--secoc-state-file",
        type=Path,
        metavar="PATH",
        default=None,
        help="keep the actuator's last accepted SecOC freshness value in PATH, so a restarted "
        "car refuses a recording of an earlier drive (default: accept from 0)",
    )
    parser.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a sensor fault KIND@START[-END][:KEY=VALUE,...] (simulated seconds); "
        "repeatable. Kinds: " + ", ".join(SENSOR_KINDS) + " (see `rda run --help`)",
    )
    add_stall_argument(
        parser,
        "--gateway-stall",
        "--clock sync: the gateway is stalled over this window of simulated time (`rda "
        "gateway --stall`): send as always, but do not wait for its answers. Repeatable",
    )
    add_node_arguments(parser)
    parser.set_defaults(func=run, command="vehicle")


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec, GatewayCorrection
    from vehicle_model.params import params_with_overrides
    from vehicle_sim.actuator import ActuatorConfig
    from vehicle_sim.faults import parse_sensor_fault
    from vehicle_sim.node import VehicleNode, build_vehicle, vehicle_receive_ids
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.sensors import SENSOR_RANGES, parse_sensor, periods

    check_duration(args.duration)
    check_stats_path(args.stats_json)
    check_stalls(args.gateway_stall, args.clock, "--gateway-stall")
    check_seconds("--sync-timeout", args.sync_timeout)
    check_seconds("--gateway-wait", args.gateway_wait, zero=True)
    check_seconds("--actuator-timeout", args.actuator_timeout)
    # the sensor chain's own range for actuator_latency_s, in gateway periods
    most = round(SENSOR_RANGES["actuator_latency_s"][1] / GATEWAY_PERIOD_S)
    latency = args.actuator_latency_periods
    if latency is not None and not 0 <= latency <= most:
        raise ConfigError(
            f"expected --actuator-latency-periods in 0..{most} "
            f"(0..{most * GATEWAY_PERIOD_S * 1e3:g} ms), but got {latency}"
        )
    codec = Codec.default()
    chain = parse_sensor(args.sensor)
    dt_s = codec.cycle_time_s(GatewayCorrection)
    periods(chain.camera_period_s, dt_s, "camera_rate_hz (its period)")  # before the bus opens
    periods(chain.camera_latency_s, dt_s, "camera_latency_s")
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
    scenario = get_scenario(args.scenario)
    params_with_overrides(args.param)  # checked before the bus is opened
    faults = [parse_sensor_fault(spec) for spec in args.inject]

    def make_node(bus: Any) -> VehicleNode:
        return build_vehicle(
            bus, codec, scenario=args.scenario, params=args.param, plant=args.plant,
            actuator=actuator, clock_mode=args.clock, duration_s=args.duration,
            sync_timeout_s=args.sync_timeout, gateway_wait_s=args.gateway_wait,
            key_file=args.secoc_key_file, secoc_state_file=args.secoc_state_file,
            faults=faults, sensors=chain, gateway_stalls=args.gateway_stall,
        )  # fmt: skip

    def describe(stats: dict[str, Any]) -> str:
        line = (
            f"{scenario.name}, {stats['cycles']}/{stats['steps_planned']} cycles, sync timeouts "
            f"{stats['sync_timeouts']}, commands applied {stats['commands_applied']}, "
            f"sent {stats['sent']}"
        )
        return line + refused_corrections(stats)

    return run_node("rda vehicle", args, vehicle_receive_ids(codec), make_node, describe)


def refused_corrections(stats: dict[str, Any]) -> str:
    """``", corrections refused: E2E crc_error 60"``: the GatewayCorrection frames the car's
    receivers refused, by reason (its E2E check, then SecOC's), or "" when none was. Without
    it a gateway whose every frame fails a check showed only its sync timeouts."""
    e2e = stats["e2e"]["GatewayCorrection"]
    reasons = [f"E2E {k} {n}" for k, n in e2e.items() if k != "ok" and n]
    reasons += [f"SecOC {k} {n}" for k, n in stats["secoc"].items() if k != "ok" and n]
    return f", corrections refused: {', '.join(reasons)}" if reasons else ""


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m vehicle_sim``."""
    return standalone_main("python -m vehicle_sim", DESCRIPTION, configure, argv)
