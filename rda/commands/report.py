"""``rda report LOG``: decode a candump log into the simulator's CSV columns and plot."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rda_base.units import DEG_PER_RAD

HELP = "decode a CAN log (candump .log, .asc, .blf, ...) into CSV, summary and plot"


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "report",
        help=HELP,
        description=(
            "Decode a log written by 'rda run' (or candump -L) with the project's DBC: one row "
            "per gateway correction frame, in the same CSV columns as 'rda simulate', the same "
            "summary metrics, frame counts per ID and E2E errors. Corrections the gateway did "
            "not send (forged, or recorded and sent again: refused by SecOC, as the actuator "
            "refuses them) are left out and counted; the SecOC key is $RDA_SECOC_KEY or "
            "$RDA_SECOC_KEY_FILE, as for the nodes."
        ),
    )
    p.add_argument("log", type=Path, help="the log file")
    p.add_argument("--dbc", type=Path, help="DBC file (default: the packaged dbc/rda.dbc)")
    p.add_argument("--csv", type=Path, help="write the decoded time series here")
    p.add_argument("--plot", type=Path, help="write a Fig. 10-style PNG here")
    p.add_argument("--summary-json", type=Path, help="write the summary metrics as JSON")
    p.set_defaults(func=run)


def _degrees(rad: float | None, digits: int) -> str:
    """An angle in deg, or why it is not known (the driver's true path needs SimTruth)."""
    return "n/a (no SimTruth)" if rad is None else f"{rad * DEG_PER_RAD:.{digits}f} deg"


def format_log_summary(s: dict[str, Any]) -> str:
    deg = DEG_PER_RAD
    if s["departed"] is None:
        road = "the car's position is not in the log (no SimTruth frames)"
    else:
        verdict = "LEFT THE ROAD" if s["departed"] else "stayed on the road"
        road = (
            f"{verdict}: max |y_cg| {s['max_abs_y_cg_m']:.2f} m "
            f"(border {s['road_border_m']:.2f} m)"
        )
    y_la = s["max_abs_y_la_m"]
    camera = "no CameraLane value" if y_la is None else f"max |y_la| {y_la:.2f} m"
    lines = [
        f"{road}, {camera} (y_L {s['y_L_m']:.2f} m)",
        f"correction: max {s['max_abs_correction_rad'] * deg:.3f} deg, before the driver's path "
        f"was unsafe {_degrees(s['correction_before_first_unsafe_rad'], 4)}, residual "
        f"{s['residual_correction_rad'] * deg:.4f} deg, acting {s['intervention_time_s']:.2f} s",
        f"{s['frames']} frames over {s['duration_s']:.2f} s; E2E errors: "
        f"{sum(s['e2e_errors'].values())}; gateway overruns: {s['overruns']}",
    ]
    if s.get("foreign_corrections"):
        from rda.genuine import foreign_note

        lines.append(foreign_note(s["foreign_corrections"], ""))
    modes = s.get("gateway_modes") or []
    if modes:
        quiet = ("NONE", "DISABLED")
        shown = " > ".join(
            m["mode"] + ("" if m["reason"] in quiet else f" ({m['reason']})") + f" {m['t_s']:.2f} s"
            for m in modes[:12]
        )
        more = f" ... ({len(modes) - 12} more)" if len(modes) > 12 else ""
        lines.append(f"gateway modes (GatewayStatus): {shown}{more}")
    lines += [f"  {name:<24} {n:>7}" for name, n in s["frames_per_id"].items()]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec, load_database
    from dbc.secoc import load_key
    from rda.logs import (
        another_run_note,
        another_run_starts,
        decode_frames,
        frames_summary,
        read_log,
    )
    from rda.outputs import check_outputs, write_json, writing

    check_outputs(csv=args.csv, summary_json=args.summary_json, plot=args.plot, reads=args.log)
    codec = Codec(load_database(args.dbc)) if args.dbc else Codec.default()
    frames = read_log(args.log)
    # the key once the log is known good: a bad log is one line, without the key's warning
    trace, summary = frames_summary(frames, decode_frames(frames, codec), codec, load_key())
    print(format_log_summary(summary))
    again = another_run_starts(frames, codec)
    if again:
        print(another_run_note(again))
    if args.csv:
        with writing("--csv", args.csv):
            trace.write_csv(args.csv)
    if args.summary_json:
        write_json("--summary-json", args.summary_json, summary)
    if args.plot:
        from rda.plots import plot_traces

        with writing("--plot", args.plot):
            plot_traces({"bus": trace}, args.plot, title=f"decoded from {args.log.name}")
        print(f"plot written to {args.plot}")
    return 0
