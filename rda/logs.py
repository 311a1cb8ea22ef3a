"""Reading candump logs back: frame counts per ID, E2E health, and the run's time series.

The log is read with python-can's ``can.LogReader`` (candump ``.log``, ``.asc``, ``.blf``
...) and every frame decoded with the shared codec, so a log tells the whole story without
the nodes' own reports.
"""

from __future__ import annotations

import contextlib
import logging
import math
import warnings
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from dbc.codec import (
    CameraLane,
    Codec,
    Decoded,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.lockstep import AnswerPairing
from rda.trace import Trace
from rda_base.errors import LogError
from timing import GATEWAY_PERIOD_S


def _unreadable() -> tuple[type[BaseException], ...]:
    """What python-can's readers raise on a damaged file: each format its own (a truncated
    BLF's ``struct.error``, a corrupt one's ``zlib.error`` or ``BLFParseError``, an empty or
    damaged SQLite file's ``sqlite3.Error``, a truncated ``.gz``'s ``EOFError``)."""
    import sqlite3
    import struct
    import zlib

    from can.io.blf import BLFParseError

    return (
        ValueError, OSError, IndexError, KeyError, TypeError, EOFError, struct.error,
        zlib.error, sqlite3.Error, BLFParseError,
    )  # fmt: skip


#: what each log suffix is expected to hold, for the error of a log that cannot be read
_FORMATS = {
    ".log": "candump -L lines '(time) channel ID#DATA'",
    ".asc": "Vector ASCII (ASC) lines",
    ".blf": "a Vector binary logging file (BLF)",
    ".csv": "python-can's CSV lines 'timestamp,arbitration_id,extended,remote,error,dlc,data'",
    ".db": "python-can's SQLite database (table 'messages')",
    ".trc": "PEAK TRC lines",
}


def _error_name(exc: BaseException) -> str:
    """``struct.error``, ``sqlite3.DatabaseError``, ``ValueError``: the exception's class by
    its module, since several are called plain ``error``."""
    module = type(exc).__module__
    name = type(exc).__qualname__
    return name if module == "builtins" else f"{module}.{name}"


class SkippedLinesWarning(UserWarning):
    """A log's reader skipped lines it could not parse (python-can's TRC reader does, with
    one logged warning per line, where the other text readers raise)."""


class _Collect(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(" ".join(record.getMessage().split()))


@contextlib.contextmanager
def _skipped_lines(path: Path) -> Iterator[None]:
    """While a log is read: python-can's warnings of lines it skipped, kept from stderr, and
    then said once, in one line (a :class:`SkippedLinesWarning`: how many, and the first)."""
    readers = logging.getLogger("can.io")
    collect = _Collect()
    propagate = readers.propagate
    readers.addHandler(collect)
    readers.propagate = False
    try:
        yield
    finally:
        readers.removeHandler(collect)
        readers.propagate = propagate
    if collect.lines:
        n = len(collect.lines)
        warnings.warn(
            f"log file {path}: {n} line{'s' if n > 1 else ''} python-can could not parse "
            f"{'were' if n > 1 else 'was'} skipped; the first: {collect.lines[0]}",
            SkippedLinesWarning,
            stacklevel=3,
        )


def read_log(path: str | Path) -> list[can.Message]:
    """All frames of a log file; a missing or corrupt file is a LogError."""
    p = Path(path)
    if p.is_dir():
        raise LogError(f"log file {p} is a directory; expected a CAN log file")
    if not p.is_file():
        raise LogError(f"log file {p} does not exist")
    try:
        with _skipped_lines(p), can.LogReader(str(p)) as reader:
            frames = [m for m in reader if not m.is_error_frame]
    except _unreadable() as exc:
        kind = "".join(p.suffixes[-2:]) if p.suffix == ".gz" else (p.suffix or "(no suffix)")
        inner = p.with_suffix("").suffix if p.suffix == ".gz" else p.suffix
        expected = _FORMATS.get(inner, f"python-can's format for {kind}")
        packed = ", gzip-compressed" if p.suffix == ".gz" else ""
        raise LogError(
            f"log file {p} is not a readable {kind} CAN log: expected {expected}{packed}, but "
            f"could not parse it ({_error_name(exc)})"
        ) from exc
    if not frames:
        raise LogError(f"log file {p} holds no CAN frames")
    return frames


#: how far a log's time may go back before it reads as two runs in one file [s]
TIME_BACK_S = 1.0


def another_run_starts(
    frames: Sequence[can.Message], codec: Codec, by_s: float = TIME_BACK_S
) -> list[int]:
    """Where a log starts again: the index of each frame stamped more than ``by_s`` before
    the one before it, or of each SimSync whose cycle is below the last one's. One run's
    log never does either (its frames are stamped as they arrive, its cycles count up); two
    logs in one file (``cat a.log b.log``) do. A lock-step run in one process takes a few
    milliseconds of wall time a second, so there the cycle tells, not the time."""
    sync_id = codec.frame_id(SimSync)
    last_cycle = -1
    found: list[int] = []
    for i, msg in enumerate(frames):
        back = i > 0 and msg.timestamp < frames[i - 1].timestamp - by_s
        if msg.arbitration_id == sync_id and not msg.is_extended_id:
            decoded = codec.decode(msg)
            if decoded is not None and decoded.ok and isinstance(decoded.frame, SimSync):
                back = back or decoded.frame.cycle < last_cycle
                last_cycle = decoded.frame.cycle
        if back:
            found.append(i)
    return found


def another_run_note(where: list[int]) -> str:
    """The one line that says a log starts again (:func:`another_run_starts`)."""
    shown = ", ".join(map(str, where[:3])) + (", ..." if len(where) > 3 else "")
    return (
        f"the log starts again at frame {shown} (its time or its SimSync cycle goes back): "
        "more than one run in one file? It is read as one run, and what it reports mixes them"
    )


@dataclass
class LogStats:
    frames: int = 0
    per_id: Counter[int] = field(default_factory=Counter)
    e2e_errors: Counter[int] = field(default_factory=Counter)
    unknown_ids: Counter[int] = field(default_factory=Counter)
    max_overrun_count: int = 0
    #: GatewayCorrection frames the gateway did not send, left out (:mod:`rda.genuine`)
    foreign_corrections: int = 0
    #: the gateway's mode changes as GatewayStatus showed them: (time [s], mode, reason)
    modes: list[tuple[float, str, str]] = field(default_factory=list)

    def by_name(self, codec: Codec) -> dict[str, int]:
        out: dict[str, int] = {}
        for fid, n in sorted(self.per_id.items()):
            ft = codec.frame_type(fid)
            out[f"0x{fid:03X} {ft.__name__ if ft else 'unknown'}"] = n
        return out


def decode_frames(
    frames: Sequence[can.Message],
    codec: Codec,
    decoded: Sequence[Decoded | None] | None = None,
) -> Sequence[Decoded | None]:
    """Every frame of a log decoded once, for the readers that take ``decoded``
    (:func:`decode_log`, :func:`rda.fault_report.read_cycles`): a log read for both is decoded
    once, not twice (under the HIL guest's emulation a long log's decode takes seconds).
    ``decoded``, when given, is that decode already made: checked against ``frames``, and
    returned as it is."""
    if decoded is None:
        decode = codec.decode
        return [decode(m) for m in frames]
    if len(decoded) != len(frames):
        raise ValueError(f"expected {len(frames)} decoded frames, but got {len(decoded)}")
    return decoded


def decode_log(
    frames: Sequence[can.Message],
    codec: Codec,
    dt_s: float = GATEWAY_PERIOD_S,
    key: bytes | None = None,
    decoded: Sequence[Decoded | None] | None = None,
) -> tuple[Trace, LogStats]:
    """One trace row per gateway correction frame, with the latest value of everything else.

    In lock-step logs the time is the SimSync cycle times ``dt_s``; otherwise the frame's
    timestamp from the start of the log. With the SecOC ``key``, corrections the gateway did
    not send (an attacker's, ``rda run --inject spoof``/``replay``) are left out, as the
    actuator leaves them out (:func:`rda.genuine.without_foreign_corrections`).
    ``decoded`` is :func:`decode_frames` of ``frames``, if the caller has it already.
    """
    stats = LogStats()
    foreign: set[int] = set()
    if key is not None and codec.secured(GatewayCorrection):
        from dbc.secoc import Authenticator
        from rda.genuine import without_foreign_corrections

        foreign = set(without_foreign_corrections(list(frames), codec, Authenticator(key))[1])
        stats.foreign_corrections = len(foreign)
    latest: dict[str, float] = {k: math.nan for k in ("dd", "yla", "est", "ycg", "true", "speed")}
    rows: list[tuple[float, ...]] = []
    t0 = frames[0].timestamp if frames else 0.0
    pairing = AnswerPairing()  # lock step: which correction answers which SimSync
    last_mode_off = False
    stamps: list[float] = []  # receive time of each row's correction
    truth_span = [math.inf, -math.inf]  # when the simulator was publishing
    for i, (msg, dec) in enumerate(zip(frames, decode_frames(frames, codec, decoded), strict=True)):
        stats.frames += 1
        stats.per_id[msg.arbitration_id] += 1
        if dec is None:
            stats.unknown_ids[msg.arbitration_id] += 1
            continue
        if not dec.ok or dec.frame is None:
            stats.e2e_errors[msg.arbitration_id] += 1
            continue
        f = dec.frame
        if isinstance(f, SteeringAngle):
            latest["dd"] = f.delta_driver_rad
        elif isinstance(f, CameraLane):
            latest["yla"] = f.y_la_m
        elif isinstance(f, VehicleSpeed):
            latest["speed"] = f.speed_mps
        elif isinstance(f, GatewayStatus):
            latest["est"] = f.y_la_desired_est_m
            last_mode_off = f.mode == GatewayMode.OFF
            if not stats.modes or stats.modes[-1][1:] != (f.mode.name, f.reason.name):
                at = (pairing.cycle or 0) * dt_s if pairing.synced else msg.timestamp - t0
                stats.modes.append((at, f.mode.name, f.reason.name))
            stats.max_overrun_count = max(stats.max_overrun_count, f.overrun_count)
        elif isinstance(f, SimTruth):
            truth_span[0] = min(truth_span[0], msg.timestamp)
            truth_span[1] = max(truth_span[1], msg.timestamp)
            latest["ycg"] = f.y_cg_m
            latest["true"] = f.y_la_desired_true_m
        elif isinstance(f, SimSync):
            pairing.on_sync(f.cycle)
        elif isinstance(f, GatewayCorrection):
            if i in foreign:
                continue  # not the gateway's: refused by SecOC, as the actuator refuses it
            if pairing.synced:
                cycle = pairing.on_correction()
                if cycle is None:
                    continue  # the shutdown frame, or a second answer to one sync
                t = cycle * dt_s
            else:
                t = msg.timestamp - t0
            stamps.append(msg.timestamp)
            rows.append(
                (
                    t,
                    latest["dd"],
                    f.delta_correction_rad,
                    latest["ycg"],
                    latest["yla"],
                    latest["est"],
                    latest["true"],
                )
            )
    if not pairing.synced:
        if last_mode_off and rows:
            rows.pop()  # wall clock: the gateway's last zero correction at shutdown
            stamps.pop()
        if truth_span[0] <= truth_span[1]:
            # Wall clock, simulated car: only while the car was on the bus (the gateway may
            # have started before it and stopped after it).
            keep = [i for i, ts in enumerate(stamps) if truth_span[0] <= ts <= truth_span[1]]
            rows = [rows[i] for i in keep]
    if not rows:
        raise LogError("the log holds no GatewayCorrection frames to build a trace from")
    a = np.array(rows, dtype=float)
    cols = [np.ascontiguousarray(a[:, i]) for i in range(7)]
    trace = Trace(cols[0], cols[1], cols[2], cols[3], cols[4], cols[5], cols[6])
    return trace, stats


def log_summary(
    log: Path, dbc: Path | None = None, key: bytes | None = None
) -> tuple[Trace, dict[str, Any]]:
    """Decode ``log`` and compute the run summary from the bus alone (genuine corrections
    only, if the SecOC ``key`` is given: see :func:`decode_log`)."""
    from dbc.codec import load_database

    codec = Codec(load_database(dbc)) if dbc else Codec.default()
    frames = read_log(log)
    return frames_summary(frames, decode_frames(frames, codec), codec, key)


def frames_summary(
    frames: Sequence[can.Message],
    decoded: Sequence[Decoded | None],
    codec: Codec,
    key: bytes | None = None,
) -> tuple[Trace, dict[str, Any]]:
    """:func:`log_summary` of a log already read (``frames``) and decoded (``decoded``)."""
    from rda.trace import summarize
    from vehicle_model.highway import HIGHWAY

    trace, stats = decode_log(frames, codec, key=key, decoded=decoded)
    summary = summarize(trace, HIGHWAY.safe_limit_m, HIGHWAY.road_border_m)
    summary.update(
        frames=stats.frames,
        frames_per_id=stats.by_name(codec),
        e2e_errors={f"0x{k:03X}": v for k, v in stats.e2e_errors.items()},
        unknown_ids={f"0x{k:03X}": v for k, v in stats.unknown_ids.items()},
        overruns=stats.max_overrun_count,
        foreign_corrections=stats.foreign_corrections,
        gateway_modes=[{"t_s": t, "mode": m, "reason": r} for t, m, r in stats.modes],
        duration_s=float(trace.t_s[-1] - trace.t_s[0]) if trace.t_s.size else 0.0,
    )
    return trace, summary
