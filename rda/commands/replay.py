"""``rda replay LOG [LOG ...]``: re-run the gateway on logged runs.

A lock-step log is replayed bit-exactly (:mod:`rda.replay`); a wall-clock log open loop on a
100 Hz grid in the log's time (:mod:`rda.open_loop`). Several logs run in parallel.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from rda.choices import method_names
from rda_base.errors import LogError, UsageError

DEG_PER_RAD = 57.29577951308232


HELP = "feed logged runs through the gateway: lock-step logs bit-exactly, wall-clock ones open loop"


DESCRIPTION = """\
Feed the input frames of logged runs through the gateway's own code.

A lock-step log (rda run --clock sync, or candump -L of one) is checked byte for byte:
every GatewayCorrection and GatewayStatus it produces must equal the logged one. Prints
each mismatch (the frames aligned as a diff aligns them: one frame missing or extra is one
mismatch); exits 1 if there is any. The gateway's own faults replay too: the cycles no
correction answers are stalled in the replay as in the run (--inject gateway-stall), and a
gateway killed and started again (gateway-kill@T1-T2) is started afresh where its first
hello is (exact for runs in one process). A gateway killed between a cycle's status and
its answer is replayed up to where it stopped, and the cycle is named. A log that lost
frames is read for what it still says: a missing correction is one mismatch (the
corrections' SecOC freshness counts the ones sent), a missing SimSync is put back, and gaps
in the inputs' E2E counters are named.

A wall-clock log (rda run --clock wall, or a test bench's candump; no SimSync frames) is
replayed open loop: the gateway's cycle runs on a 100 Hz grid in the log's time, in
phase with the logged corrections, latching each input frame at its logged time, as fast
as it can. --out writes what it would have sent; --compare sets its corrections against
the logged ones (a pair has 'the same inputs' when both gateways latched the same input
frames; while every cycle so far did, the corrections must be identical: exits 1 if they
are not).

In either kind of log, corrections the gateway did not send (forged, or recorded and sent
again) are left out, as the actuator's SecOC check leaves them out; that needs the key the
gateway ran with ($RDA_SECOC_KEY or $RDA_SECOC_KEY_FILE).

Several logs run in parallel on the local cores, or on a Dask cluster with --scheduler
(needs the 'scale' extra). A log that cannot be read is named with its reason and the
others still replay; the exit status is then 2.
"""


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "replay",
        help=HELP,
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("log", type=Path, nargs="+", help="log files (candump .log, .asc, .blf, ...)")
    p.add_argument(
        "--method",
        choices=method_names(),
        default="proposed",
        help="the method the logged gateway ran (default proposed)",
    )
    p.add_argument(
        "--controller",
        type=Path,
        help="the controller the logged gateway ran: a JSON, or a packaged bank's name: "
        "leadlag (the default), hinf-2026",
    )
    p.add_argument("--dbc", type=Path, help="DBC file (default: the packaged dbc/rda.dbc)")
    p.add_argument(
        "--max-report",
        type=int,
        default=10,
        help="mismatches to print, for one lock-step log (default 10; with several logs each "
        "gets its count)",
    )
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="wall-clock logs: write DIR/NAME.replay.log (the log with the recorded gateway's "
        "frames replaced by the replayed ones, candump format) and DIR/NAME.replay.csv (the "
        "columns of 'rda report')",
    )
    p.add_argument(
        "--compare",
        action="store_true",
        help="wall-clock logs: report the replayed corrections against the logged ones",
    )
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="local processes for several logs (default: one per core)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the logs on the Dask scheduler at ADDRESS (e.g. tcp://127.0.0.1:8786) "
        "instead of local processes",
    )
    p.set_defaults(func=run)


def _fmt(codec: Any, msg: Any) -> str:
    if msg is None:
        return "(none)"
    dec = codec.decode(msg)
    what = dec.frame if dec is not None else "?"
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()} {what}"


def _bit_exact_single(args: argparse.Namespace, codec: Any, frames: list[Any]) -> int:
    """One lock-step log: the detailed bit-exact report."""
    from gateway.control_law import Method
    from gateway.node import checked_bank
    from rda.replay import replay

    result = replay(frames, codec, checked_bank(codec, args.controller), Method(args.method))
    for n, mm in enumerate(result.mismatches[: args.max_report], start=1):
        # mm.index: where in the gateway's logged frames (two may share one: a frame
        # missing from the log against one the replay sent, and the next against none)
        print(f"mismatch {n} (the gateway's logged frame #{mm.index}, cycle {mm.cycle}):")
        print(f"  logged:   {_fmt(codec, mm.expected)}")
        print(f"  replayed: {_fmt(codec, mm.produced)}")
    if len(result.mismatches) > args.max_report:
        print(f"... and {len(result.mismatches) - args.max_report} more mismatches")
    for note in result.notes():
        print(note)
    verdict = "bit-exact" if result.ok else f"{len(result.mismatches)} MISMATCHES"
    print(
        f"replayed {result.cycles} gateway cycles; compared {result.compared} gateway frames: "
        f"{verdict}"
    )
    return 0 if result.ok else 1


def format_result(result: Any) -> str:
    """One or two lines for one replayed log."""
    if not result.replayed:
        return f"{result.name}: NOT REPLAYED: {'; '.join(result.notes)}"
    if result.kind == "sync":
        verdict = "bit-exact" if result.bit_exact else f"{result.mismatches} MISMATCHES"
        head = (
            f"{result.name}: lock step, {result.mode_cycles['cycles']} cycles, compared "
            f"{result.compared_frames} gateway frames: {verdict}"
        )
        return "\n  ".join([head, *result.notes])
    modes = ", ".join(f"{k} {v}" for k, v in result.mode_cycles.items())
    line = f"{result.name}: open loop, {len(result.cycles)} cycles ({modes})"
    line += "".join(f"\n  {note}" for note in result.notes)
    c = result.comparison
    if c is not None and c.paired == 0:
        line += "\n  nothing to compare: no logged GatewayCorrection falls on the replayed grid"
    elif c is not None:
        line += (
            f"\n  compared {c.paired} logged corrections: {c.identical} identical; "
            f"{c.same_inputs} with the same inputs ({c.uncertain} uncertain), "
            f"{c.identical_same_inputs} of them identical; "
            f"the first {c.same_history} in step ({c.mismatched_in_history} differ); max diff "
            f"{c.max_abs_diff_rad * DEG_PER_RAD:.4f} deg, with the same inputs "
            f"{c.max_abs_diff_same_inputs_rad * DEG_PER_RAD:.4f} deg (peak "
            f"{c.peak_logged_rad * DEG_PER_RAD:.3f} deg); correcting cycles (GWC_Active, "
            f"a non-zero angle) logged {c.logged_active}, replayed {c.replayed_active}"
        )
        if c.mismatched_in_history:
            line += (
                f"\n  DIFFERENT: {c.mismatched_in_history} corrections differ while every cycle "
                "so far latched the same inputs (a log without GatewayStatus frames does not "
                "show where the gateway was switched off, and its fade-out counts here)"
            )
    return line


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec, load_database

    if args.max_report < 0:
        raise UsageError(f"expected --max-report >= 0, but got {args.max_report}")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"expected --workers >= 1, but got {args.workers}")
    if args.out is not None:
        from rda.outputs import check_output_folder

        if not args.out.is_dir():
            what = "is a file" if args.out.exists() else "does not exist"
            raise UsageError(f"--out: expected an existing folder, but {args.out} {what}")
        check_output_folder("--out", args.out)  # before the replay: a folder it can write in
    codec = Codec(load_database(args.dbc)) if args.dbc else Codec.default()
    wall_options = args.out is not None or args.compare  # what a lock-step log cannot take
    if len(args.log) == 1 and not wall_options and args.scheduler is None:
        from dbc.codec import SimSync
        from rda.logs import read_log

        frames = read_log(args.log[0])
        sync_id = codec.frame_id(SimSync)
        if any(m.arbitration_id == sync_id for m in frames):
            return _bit_exact_single(args, codec, frames)
    from rda.open_loop import OpenLoopResult, ReplayOptions
    from rda.outputs import writing
    from rda.replay_jobs import LogJob, replay_many, write_outputs

    jobs: list[LogJob] = []
    missing: dict[int, OpenLoopResult] = {}  # by place among the logs: a file not there
    for place, path in enumerate(args.log):
        try:
            jobs.append(LogJob.from_path(path))
        except LogError as exc:
            if len(args.log) == 1:
                raise
            missing[place] = OpenLoopResult(name=str(path), kind="error", notes=[str(exc)])
    options = ReplayOptions(
        method=args.method,
        controller=str(args.controller) if args.controller else None,
        dbc=str(args.dbc) if args.dbc else None,
    )
    done = [0]

    def progress(result: Any) -> None:
        done[0] += 1
        if len(jobs) > 1:
            print(f"[{done[0]}/{len(jobs)}] {result.name}", file=sys.stderr, flush=True)

    results = replay_many(
        jobs, options, with_compare=args.compare, workers=args.workers,
        scheduler=args.scheduler, progress=progress,
    )  # fmt: skip
    for place in sorted(missing):  # in the order the logs were given
        results.insert(place, missing[place])
    if len(results) == 1 and results[0].kind == "error":
        raise LogError(results[0].notes[0])  # one log: its reason is the one line
    status = 0
    for result in results:
        print(format_result(result))
        if not result.replayed:
            continue
        if result.kind == "sync":
            status = status if result.bit_exact else 1
            if wall_options:
                print("  (a lock-step log: --out and --compare are for wall-clock logs)")
            continue
        if result.comparison is not None and result.comparison.mismatched_in_history:
            status = 1  # the same code on the same inputs gave another correction
        if args.out is not None:
            with writing("--out", args.out):
                log_path, csv_path = write_outputs(result, args.out, codec)
            print(f"  wrote {log_path} and {csv_path}")
    lost = [r for r in results if r.kind == "lost"]
    if lost:  # after the logs done, which are printed (and written) above
        from rda_base.errors import WorkerLostError

        raise WorkerLostError(
            f"{len(lost)} of {len(results)} logs were not replayed: {lost[0].notes[0]}; "
            "those above were"
        )
    unreadable = [r.name for r in results if r.kind == "error"]
    if unreadable:  # bad input: the others were replayed all the same
        raise UsageError(
            f"{len(unreadable)} of {len(results)} logs could not be replayed: "
            f"{', '.join(unreadable)} (the reason above each)"
        )
    return status
