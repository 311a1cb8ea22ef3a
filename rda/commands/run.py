"""``rda run``: the main job. The car and the gateway as separate nodes on one CAN bus."""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path
from typing import Any


def add_subparser(sub: Any) -> None:
    from rda.commands.simulate import add_sensor_argument

    p = sub.add_parser(
        "run",
        help="run the vehicle simulator and the gateway on one CAN bus, log and summarise",
        description=textwrap.fill(
            "Start the vehicle simulator and the gateway as separate nodes on one bus (vcan0 "
            "if it exists and is up, else a python-can-remote hub on 127.0.0.1 that is started "
            "and stopped for you), record every frame to a candump log, and print a summary "
            "decoded from that log: safe or not, the metrics of 'rda simulate', frame counts "
            "per ID, E2E errors and overruns.",
            width=88,
        ),
        epilog="example:  rda run --scenario fig10 --log out/fig10.log --plot out/fig10.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="fig10", help="scenario (see 'rda simulate --list')")
    p.add_argument(
        "--method", choices=["proposed", "direct", "indirect", "none"], default="proposed"
    )
    p.add_argument("--duration", type=float, help="simulated time [s] (default: the scenario's)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="override a true plant parameter; repeatable")  # fmt: skip
    p.add_argument("--plant", choices=["linear", "nonlinear"], default="linear")
    add_sensor_argument(p)
    p.add_argument(
        "--clock", choices=["sync", "wall"], default="sync",
        help="sync (default): lock-step, deterministic, faster than real time; wall: real time",
    )  # fmt: skip
    p.add_argument(
        "--transport", choices=["auto", "socketcan", "remote", "virtual"], default="auto",
        help="auto (default): socketcan if CHANNEL is up, else the remote hub; virtual: both "
        "nodes in this process",
    )  # fmt: skip
    p.add_argument("--channel", default="vcan0", help="SocketCAN channel (default vcan0)")
    p.add_argument("--controller", type=Path, help="controller JSON (default: packaged bank)")
    p.add_argument(
        "--log",
        type=Path,
        default=Path("out/run.log"),
        help="candump log to write (default out/run.log; .asc/.blf also work)",
    )
    p.add_argument("--summary-json", type=Path, help="write the summary as JSON")
    p.add_argument("--plot", type=Path, help="write a Fig. 10-style PNG decoded from the log")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rda.commands.report import format_log_summary
    from rda.commands.simulate import parse_params
    from rda.errors import UsageError
    from rda.logs import log_summary
    from rda.orchestrate import RunConfig
    from rda.orchestrate import run as run_nodes
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.sensors import parse_sensor, periods

    scenario = get_scenario(args.scenario)  # fail fast, before anything starts
    parse_params(args.param)
    chain = parse_sensor(args.sensor)
    for what, value_s in (
        ("camera_rate_hz (its period)", chain.camera_period_s),
        ("camera_latency_s", chain.camera_latency_s),
        ("actuator_latency_s", chain.actuator_latency_s),
    ):
        periods(value_s, 0.01, what)  # the nodes' period: fail before anything starts
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    total = args.duration or scenario.duration_s
    config = RunConfig(
        scenario=args.scenario, method=args.method, clock=args.clock, transport=args.transport,
        channel=args.channel, duration_s=args.duration, params=tuple(args.param),
        plant=args.plant, controller=args.controller, log_path=args.log,
        sensors=tuple(args.sensor),
    )  # fmt: skip

    what = "simulated" if args.clock == "sync" else "elapsed (wall clock)"

    def progress(t_s: float) -> None:
        if not args.quiet:
            print(f"  .. {t_s:6.2f} / {total:g} s {what}", file=sys.stderr, flush=True)

    result = run_nodes(config, progress=progress)
    trace, summary = log_summary(result.log_path)
    summary.update(
        scenario=args.scenario,
        method=args.method,
        transport=result.transport,
        clock=args.clock,
        wall_time_s=result.wall_time_s,
        realtime_factor=(total / result.wall_time_s) if result.wall_time_s > 0 else None,
        log=str(result.log_path),
        gateway_sent=result.gateway_stats.get("sent", {}),
        vehicle_sent=result.vehicle_stats.get("sent", {}),
        gateway_overruns=result.gateway_stats.get("overruns", 0),
        vehicle_sync_timeouts=result.vehicle_stats.get("sync_timeouts", 0),
        gateway_mode_cycles=result.gateway_stats.get("mode_cycles", {}),
    )
    print(
        f"{args.scenario} / {args.method} over {result.transport} ({args.clock} clock): "
        f"{total:g} s simulated in {result.wall_time_s:.2f} s wall "
        f"({summary['realtime_factor']:.1f}x real time); log {result.log_path}"
    )
    print(format_log_summary(summary))
    if args.summary_json:
        args.summary_json.parent.mkdir(parents=True, exist_ok=True)
        args.summary_json.write_text(json.dumps(summary, indent=1) + "\n")
    if args.plot:
        from rda.plots import plot_traces

        args.plot.parent.mkdir(parents=True, exist_ok=True)
        title = f"{args.scenario} on {result.transport}, from the log"
        plot_traces({f"{args.method} (bus)": trace}, args.plot, title=title)
        print(f"plot written to {args.plot}")
    return 0
