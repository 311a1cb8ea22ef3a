"""``rda bench [--json]``: the performance figures of issue 10, measured now, as one table."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rda_base.errors import UsageError

HELP = "measure the gateway cycle, loop lateness, lock-step speed-ups and node start-up"


DESCRIPTION = """\
Measure the project's performance figures in one run and print them as one table (or
JSON with --json), with issue 10's targets next to them: the gateway's whole cycle in
process and its cantools floor, the lateness of the 100 Hz wall-clock loop against a
bare sleep loop on the same deadlines, the cycles in 60 s, the speed-up of lock-step
runs in one process and over the remote hub, and the gateway's start-up time. Progress
goes to stderr. The defaults take two to three minutes; --quick gives every figure from
tiny sizes (seconds, noisy).
"""


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "bench",
        help=HELP,
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes: 500 cycles, 1 s loops, fig2 for 1 s, one run each",
    )
    p.add_argument("--cycles", type=int, metavar="N", help="in-process cycles (default 20000)")
    p.add_argument(
        "--cycles-seconds",
        type=float,
        metavar="S",
        help="wall-clock gateway run [s] for the lateness and cycle count (default 60; "
        "cycles_in_60_s is null unless it is 60)",
    )
    p.add_argument(
        "--bare-seconds", type=float, metavar="S", help="bare sleep loop [s] (default 20)"
    )
    p.add_argument(
        "--sync-runs", type=int, metavar="N", help="lock-step runs per transport (default 3)"
    )
    p.add_argument("--sync-scenario", metavar="NAME", help="lock-step scenario (default fig10)")
    p.add_argument(
        "--start-runs", type=int, metavar="N", help="gateway start-ups timed (default 3)"
    )
    p.set_defaults(func=run)


def config_from(args: argparse.Namespace) -> Any:
    from rda.bench import BenchConfig

    quick = BenchConfig(
        cycles=500, cycles_seconds=1.0, bare_seconds=1.0, sync_runs=1,
        sync_scenario="fig2", sync_duration_s=1.0, start_runs=1, campaign_vehicles=64,
        python_control_runs=1, floor_periods=100,
    )  # fmt: skip
    base = quick if args.quick else BenchConfig()
    changes: dict[str, Any] = {}
    for name in ("cycles", "cycles_seconds", "bare_seconds", "sync_runs", "sync_scenario",
                 "start_runs"):  # fmt: skip
        value = getattr(args, name)
        if value is not None:
            changes[name] = value
    for name in ("cycles", "sync_runs", "start_runs"):
        if name in changes and changes[name] < 1:
            raise UsageError(f"expected --{name.replace('_', '-')} >= 1, but got {changes[name]}")
    from busnode.cli import check_seconds

    for name in ("cycles_seconds", "bare_seconds"):
        if name in changes:
            check_seconds(f"--{name.replace('_', '-')}", changes[name])
    if "sync_scenario" in changes:
        from vehicle_sim.scenarios import get_scenario

        get_scenario(changes["sync_scenario"])  # an unknown one is a ScenarioError
    import dataclasses

    return dataclasses.replace(base, **changes)


def _verdict(key: str, value: Any) -> str:
    from rda.bench import TARGETS

    if key not in TARGETS:
        return ""
    op, target = TARGETS[key]
    if value is None:
        return f"{op} {target:g}"
    if op == "<=":
        met = value <= target
    elif op == ">=":
        met = value >= target
    else:  # "6000 +-"
        met = abs(value - 6000) <= target
    return f"{op} {target:g}  {'met' if met else 'NOT met'}"


def format_table(figures: dict[str, Any]) -> str:
    from rda.bench import KEYS

    rows = []
    for key in KEYS:
        value = figures[key]
        if value is None:
            text = figures["notes"].get(key, "not measured (see --cycles-seconds)")
        elif isinstance(value, int):
            text = str(value)
        else:
            text = f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
        rows.append((key, text, _verdict(key, value)))
    width = max(len(r[0]) for r in rows)
    vwidth = max(len(r[1]) for r in rows if r[2]) if rows else 0
    lines = [f"{k:<{width}}  {v:<{vwidth}}  {t}".rstrip() for k, v, t in rows]
    also = figures["also"]
    piece, floor = also["cycle_pieces_us"], also["codec_floor_pieces_us"]
    rest = figures["cycle_us_p50"] - sum(piece.values())
    lines.append(
        f"also: the cycle by piece (us, each timed alone): decode {piece['decode']:.3g} "
        f"(cantools {floor['decode']:.3g}), latches {piece['latch']:.3g}, ECU "
        f"{piece['ecu']:.3g}, encode {piece['encode']:.3g} (cantools {floor['encode']:.3g}), "
        f"SecOC {piece['secoc']:.3g}; the rest (bookkeeping, send) {rest:.2g}"
    )
    lines.append(
        f"also: the cycle's library calls alone (cantools, the CRC, the CMAC, the frames) "
        f"{also['library_floor_us_p50']:.3g} us, {also['library_floor_over_codec_floor']:.3g} "
        "times the codec floor: the least the cycle could cost with these libraries"
    )
    lines.append(
        f"also: control law step {also['law_step_us']:.3g} us scalar, "
        f"{also['law_batch_ns_per_vehicle']:.3g} ns per vehicle batched (10 000)"
    )
    lines.append(
        f"also: both nodes' work {also['nodes_us_per_period']:.3g} us a lock-step period with no "
        f"bus (at most {also['sync_inprocess_ceiling']:.3g}x real time); one hand-off between "
        f"two threads {also['thread_round_trip_us']:.3g} us"
    )
    m = figures["measured"]
    lines.append(
        f"({m['date_utc']} UTC, Python {m['python']}; {m['cycles']} cycles in process; "
        f"wall-clock loop {m['cycles_seconds']:g} s ({m['cycles_run']} cycles of "
        f"{m['cycles_expected']}, {m['overruns']} overruns: {m['overruns_woken_late']} woken "
        f"late, {m['overruns_work']} from the work; latest wake-up "
        f"{m['lateness_us_max'] / 1000:.3g} ms), bare loop {m['bare_seconds']:g} s (latest "
        f"{m['bare_loop_lateness_us_max'] / 1000:.3g} ms, {m['bare_loop_overruns']} overruns); "
        f"lock step {m['sync_scenario']} x{m['sync_runs']}; {m['start_runs']} start-ups; "
        f"node modules: {m['compiled']})"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from rda.bench import run_bench

    config = config_from(args)

    def progress(text: str) -> None:
        print(f"rda bench: {text} ...", file=sys.stderr, flush=True)

    figures = run_bench(config, progress)
    if args.json:
        print(json.dumps(figures, indent=1))
    else:
        print(format_table(figures))
    return 0
