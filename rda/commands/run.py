"""``rda run``: the main job. The car and the gateway as separate nodes on one CAN bus."""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import textwrap
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rda.choices import method_names

HELP = "run the vehicle simulator and the gateway on one CAN bus, log and summarise"

if TYPE_CHECKING:
    from rda.faults import FaultPlan
    from rda.wiring import NodePlan


def fault_help() -> str:
    from rda.faults import help_text

    return help_text()


def add_subparser(sub: Any) -> None:
    from gateway.cli import add_deadline_fault_argument
    from vehicle_sim.sensors import add_sensor_argument

    p = sub.add_parser(
        "run",
        help=HELP,
        description=textwrap.fill(
            "Start the vehicle simulator and the gateway as separate nodes on one bus (vcan0 "
            "if it exists and is up, else a python-can-remote hub on 127.0.0.1 that is started "
            "and stopped for you), record every frame to a candump log, and print a summary "
            "decoded from that log: safe or not, the metrics of 'rda simulate', frame counts "
            "per ID, E2E errors and overruns.",
            width=88,
        ),
        epilog="example:  rda run --scenario fig10 --log out/fig10.log --plot out/fig10.png\n"
        "          rda run --scenario fig2 --transport virtual --inject camera-dropout@2.0-2.5 "
        "--inject gateway-kill@3.0-3.5\n\n" + fault_help(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--scenario", default="fig10", help="scenario (see 'rda simulate --list')")
    p.add_argument(
        "--method", choices=method_names(), default="proposed"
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
    p.add_argument(
        "--controller",
        type=Path,
        help="controller JSON, or a packaged bank's name: leadlag (the default), hinf-2026",
    )
    p.add_argument(
        "--log",
        type=Path,
        default=Path("out/run.log"),
        help="the bus log to write (default out/run.log, candump); python-can picks the "
        "format by the suffix: .log .asc .blf .csv .db .mf4 .trc, optionally .gz",
    )
    p.add_argument("--summary-json", type=Path, help="write the summary as JSON")
    p.add_argument("--plot", type=Path, help="write a Fig. 10-style PNG decoded from the log")
    p.add_argument(
        "--inject", action="append", default=[], metavar="SPEC",
        help="inject a fault, KIND@START[-END][:KEY=VALUE,...] in simulated seconds; "
        "repeatable (kinds below). Lock step (--clock sync) only",
    )  # fmt: skip
    add_deadline_fault_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(func=run)


def describe_transport(transport: str, channel: str) -> str:
    """The transport in words a newcomer reads on a plot."""
    return {
        "socketcan": f"two processes on SocketCAN {channel}",
        "remote": "two processes over the local CAN hub",
        "virtual": "one process, in-memory CAN bus",
    }.get(transport, transport)


def run(args: argparse.Namespace) -> int:
    from busnode.cli import check_duration
    from rda.commands.simulate import parse_params
    from rda.faults import parse_faults
    from rda.orchestrate import RunConfig
    from rda.outputs import check_outputs
    from rda.wiring import NodePlan
    from rda_base.errors import FaultSpecError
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
    check_duration(args.duration)
    check_outputs(log=args.log, summary_json=args.summary_json, plot=args.plot)
    from dbc.secoc import KEY_ENV, KEY_FILE_ENV, load_key

    if os.environ.get(KEY_ENV) or os.environ.get(KEY_FILE_ENV):
        load_key()  # a bad key fails here, before anything starts
    faults = parse_faults(args.inject)
    if faults and args.clock != "sync":
        raise FaultSpecError("--inject needs --clock sync (fault windows are in simulated time)")
    total = args.duration or scenario.duration_s
    for window in faults.windows:  # a window the run never reaches would report nothing
        if window.start_s >= total - 1e-9:
            raise FaultSpecError(
                f"--inject {window.text!r}: starts at {window.start_s:g} s, at or after the "
                f"run's end; expected START below the run's {total:g} s"
            )
    with tempfile.TemporaryDirectory(prefix="rda-faults-") as tmp:
        plan = NodePlan(
            scenario=args.scenario, method=args.method, clock=args.clock,
            duration_s=args.duration, params=tuple(args.param), plant=args.plant,
            controller=args.controller, inject=faults.sensor_specs,
            sensors=tuple(args.sensor), deadline_fault=args.deadline_fault,
            gateway_stalls=faults.stalls_s,
        )  # fmt: skip
        plan = fault_plan(plan, faults, args.transport, Path(tmp))
        config = RunConfig(plan, args.transport, args.channel, args.log, faults)
        return _run(args, config, total)


def fault_plan(plan: NodePlan, faults: FaultPlan, transport: str, tmp: Path) -> NodePlan:
    """``plan`` as faults need it: a gateway that can be killed keeps its SecOC freshness in
    a file (so its restart resumes above it), and on two processes the vehicle waits 0.1 s
    (wall) for an answer instead of 1 s, so the cycles without a gateway pass quickly."""
    if faults.kill_s is None:
        return plan
    sync_timeout_s = plan.sync_timeout_s if transport == "virtual" else 0.1
    return replace(plan, freshness_file=tmp / "freshness", sync_timeout_s=sync_timeout_s)


def _run(args: argparse.Namespace, config: Any, total: float) -> int:
    from dbc.codec import Codec
    from rda.commands.report import format_log_summary
    from rda.logs import decode_frames, frames_summary, read_log
    from rda.orchestrate import run as run_nodes
    from rda.outputs import write_json, writing

    what = "simulated" if args.clock == "sync" else "elapsed (wall clock)"

    def progress(t_s: float) -> None:
        if not args.quiet:
            print(f"  .. {t_s:6.2f} / {total:g} s {what}", file=sys.stderr, flush=True)

    result = run_nodes(config, progress=progress)
    from dbc.secoc import load_key

    # here for every transport, and so its warning if it is the development key: the nodes of
    # a remote run said it out of sight (once a process: one here has said it already)
    run_key = load_key()
    # an attacker's corrections are in the log too: only genuine ones count
    key = run_key if config.faults else None
    codec = Codec.default()
    frames = read_log(result.log_path)
    decoded = decode_frames(frames, codec)  # once, for the summary and the fault report
    trace, summary = frames_summary(frames, decoded, codec, key=key)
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
        gateway_deadlines=result.gateway_stats.get("deadlines", {}),
        vehicle_sync_timeouts=result.vehicle_stats.get("sync_timeouts", 0),
        gateway_mode_cycles=result.gateway_stats.get("mode_cycles", {}),
    )
    if config.faults:
        from rda.fault_report import fault_summary, read_cycles

        assert key is not None
        cycles = read_cycles(frames, codec, key, decoded)
        summary.update(
            faults=fault_summary(cycles, config.faults.windows),
            attacker_sent=result.attacker_sent,
            log_secoc=cycles.secoc,
            actuator_secoc=result.vehicle_stats.get("secoc", {}),
            vehicle_faults_applied=result.vehicle_stats.get("faults_applied", {}),
        )
    print(
        f"{args.scenario} / {args.method} over {result.transport} ({args.clock} clock): "
        f"{total:g} s simulated in {result.wall_time_s:.2f} s wall "
        f"({summary['realtime_factor']:.1f}x real time); log {result.log_path}"
    )
    print(format_log_summary(summary))
    deadlines = summary["gateway_deadlines"]
    if deadlines.get("stalled_cycles") or deadlines.get("fault_cycles"):
        print(
            f"gateway deadlines: {deadlines.get('stalled_cycles', 0)} cycles stalled (injected), "
            f"{deadlines['fault_cycles']} cycles in FAULT (more than {deadlines['max_missed']} "
            f"of {deadlines['window_cycles']} skipped)"
        )
    if config.faults:
        from rda.fault_report import format_fault_summary

        print(format_fault_summary(summary["faults"]))
    if args.summary_json:
        args.summary_json.parent.mkdir(parents=True, exist_ok=True)
        write_json("--summary-json", args.summary_json, summary)
    if args.plot:
        from rda.plots import plot_traces

        args.plot.parent.mkdir(parents=True, exist_ok=True)
        where = describe_transport(result.transport, args.channel)
        title = f"{args.scenario}: {where}, from the log"
        with writing("--plot", args.plot):
            plot_traces({f"{args.method} (bus)": trace}, args.plot, title=title)
        print(f"plot written to {args.plot}")
    return 0
