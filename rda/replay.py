"""Bit-exact replay of a lock-step log through the gateway's own logic.

The logged input frames (and SimSync frames) are fed, in log order, to a fresh
:class:`gateway.node.GatewayNode` with no bus, exactly as its sync loop feeds them; its output
frames are compared byte for byte with the GatewayCorrection and GatewayStatus frames in the
log. The "hello" status frames a gateway sends before the first SimSync are replayed where
the log has them (how many there are depends on wall time; what they hold does not).

A SimSync the logged gateway did not answer (no GatewayCorrection before the next SimSync)
is a cycle it did not run: a log of ``rda run --inject gateway-stall``. The replayed gateway
is stalled over the same cycles (:func:`stalled_windows`), so such a log replays bit-exactly
too. A gateway killed and restarted (``gateway-kill``) came back as a new process, with its
state reset; the replay does not restart one, and reports the cycles after the kill as
mismatches.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from dbc.codec import Codec, GatewayCorrection, GatewayStatus, SimSync
from dbc.lockstep import wire_cycle
from dbc.secoc import AUTHENTIC_LENGTH, Authenticator
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank
from gateway.node import GatewayNode, gateway_receive_ids
from rda_base.errors import LogError, UsageError
from timing.clock import FakeClock


@dataclass
class Mismatch:
    index: int  #: position among the compared gateway frames
    cycle: int | None
    expected: can.Message | None  #: from the log
    produced: can.Message | None  #: by the replayed gateway


@dataclass
class ReplayResult:
    compared: int
    cycles: int
    mismatches: list[Mismatch] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.mismatches and self.compared > 0


def _same(a: can.Message, b: can.Message) -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


def recover_freshness(
    authenticator: Authenticator, frame: bytes, search_blocks: int = 1 << 16
) -> int:
    """The full freshness value a logged secured frame was sent with, found from its MAC.

    The frame carries the value's low 8 bits; the candidates ``low + 256 j`` are tried until
    one reproduces the frame's MAC (a gateway started with a freshness file does not start at
    0). Raises LogError if none of the first ``search_blocks`` does: the log was made with
    another key.
    """
    authentic, low, mac = frame[:AUTHENTIC_LENGTH], frame[AUTHENTIC_LENGTH], frame[5:8]
    for j in range(search_blocks):
        fv = low + 256 * j
        if authenticator.truncated_mac(authentic, fv) == mac:
            return fv
    raise LogError(
        "the log's GatewayCorrection MACs do not match this SecOC key: expected the key the "
        "gateway ran with (--secoc-key-file, $RDA_SECOC_KEY or $RDA_SECOC_KEY_FILE)"
    )


def stalled_windows(frames: list[can.Message], codec: Codec) -> list[tuple[float, float]]:
    """The cycles whose good SimSync no GatewayCorrection in the log answers (none carries its
    cycle, ``GWC_SyncCycle``, before the cycle comes round again 256 cycles on; a late answer
    is an answer), as windows ``[START, END)`` of simulated time [s]
    (:class:`dbc.lockstep.Stalls`)."""
    sync_id, correction_id = codec.frame_id(SimSync), codec.frame_id(GatewayCorrection)
    period_s = codec.cycle_time_s(GatewayCorrection)
    waiting: dict[int, int] = {}  # wire cycle -> the cycle of a sync not answered yet
    unanswered: list[int] = []
    for msg in frames:
        if msg.is_extended_id or msg.arbitration_id not in (sync_id, correction_id):
            continue
        decoded = codec.decode(msg)
        if decoded is None or not decoded.ok:
            continue  # refused by the gateway (a sync) or by the car (a correction)
        frame = decoded.frame
        if isinstance(frame, SimSync):
            old = waiting.pop(wire_cycle(frame.cycle), None)
            if old is not None:
                unanswered.append(old)
            waiting[wire_cycle(frame.cycle)] = frame.cycle
        elif isinstance(frame, GatewayCorrection):
            waiting.pop(frame.sync_cycle, None)
    unanswered.extend(waiting.values())
    windows: list[tuple[float, float]] = []
    for k in sorted(unanswered):
        if windows and round(windows[-1][1] / period_s) == k:
            windows[-1] = (windows[-1][0], (k + 1) * period_s)
        else:
            windows.append((k * period_s, (k + 1) * period_s))
    return windows


def replay(
    frames: list[can.Message], codec: Codec, bank: ControllerBank, method: Method
) -> ReplayResult:
    sync_id = codec.frame_id(SimSync)
    inputs = set(gateway_receive_ids(codec))
    status_id = codec.frame_id(GatewayStatus)
    outputs = {codec.frame_id(GatewayCorrection), status_id}
    if not any(m.arbitration_id == sync_id for m in frames):
        raise UsageError(
            "the log has no SimSync frames: replay needs a lock-step (--clock sync) run"
        )
    node = GatewayNode(
        None, codec, ControlLaw(bank, LawConfig(method=method)), FakeClock(),
        clock_mode="sync", stalls=stalled_windows(frames, codec),
    )  # fmt: skip
    correction_id = codec.frame_id(GatewayCorrection)
    first = next((m for m in frames if m.arbitration_id == correction_id), None)
    if first is not None and codec.secured(GatewayCorrection):
        # the MACs are recomputed: start where the logged gateway's freshness started
        node.secoc.freshness = recover_freshness(node.secoc.authenticator, bytes(first.data))
    pending: list[can.Message] = []
    expected: list[tuple[int | None, can.Message]] = []
    produced: list[tuple[int | None, can.Message]] = []
    synced = False
    for msg in frames:
        fid = msg.arbitration_id
        if fid in outputs and not msg.is_extended_id:
            expected.append((node.last_sync_cycle, msg))
            if not synced and fid == status_id:  # a hello, sent by run_sync until the first sync
                produced.append((None, node.status_frame(0.0)))
            continue
        if fid not in inputs:
            continue  # the gateway's kernel filter would have dropped it
        out = node.on_sync_stream(msg, pending)
        if fid == sync_id:
            synced = synced or node.last_sync_cycle is not None
        if out:
            produced.extend((node.last_sync_cycle, m) for m in out)
    last = node.last_sync_cycle or 0
    produced.extend((last, m) for m in node.shutdown_frames((last + 1) * node.period_s))
    result = ReplayResult(compared=len(expected), cycles=node.cycles)
    for i in range(max(len(expected), len(produced))):
        exp = expected[i] if i < len(expected) else None
        got = produced[i] if i < len(produced) else None
        if exp is None or got is None or not _same(exp[1], got[1]):
            cycle = (exp or got or (None, None))[0]
            result.mismatches.append(
                Mismatch(i, cycle, exp[1] if exp else None, got[1] if got else None)
            )
    return result
