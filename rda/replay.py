"""Bit-exact replay of a lock-step log through the gateway's own logic.

The logged input frames (and SimSync frames) are fed, in log order, to a fresh
:class:`gateway.node.GatewayNode` with no bus, exactly as its sync loop feeds them; its output
frames are compared byte for byte with the GatewayCorrection and GatewayStatus frames in the
log. The "hello" status frames a gateway sends before the first SimSync are replayed where
the log has them (how many there are depends on wall time; what they hold does not). The
logged and the replayed frames are compared as a diff aligns them, so a frame missing or
extra is one mismatch, not every frame after it.

The gateway's own faults replay bit-exactly too:

* a SimSync no GatewayCorrection answers is a cycle the gateway did not run: it was stalled
  (``rda run --inject gateway-stall``) or dead. The replayed gateway is stalled over the same
  cycles (:func:`stalled_windows`);
* a GatewayStatus saying OFF with corrections after it is the first hello of a gateway
  killed and started again (``gateway-kill@T1-T2``): the replay starts a fresh gateway there,
  with its SecOC freshness where the log's next correction says it resumed;
* a gateway killed in the middle of a cycle, after its status and before its answer (over
  two processes a SIGKILL can land there), sent a status no correction follows, and nothing
  more until a gateway's first hello or the log's end. The replay runs that cycle and keeps
  what the dying gateway sent of it: all but the answer (:func:`cut_short_cycles`);
* the last words (a zero correction, a status OFF) are replayed where the log ends with them:
  a gateway killed for good has none.

Corrections the gateway did not send (``--inject spoof``, ``replay``, a flood on its ID) are
left out, found as the actuator finds them: a SecOC receiver refuses them
(:func:`without_foreign_corrections`).

A log that lost frames (a logger that dropped some) is read for what it still says:

* a correction missing from the log is not a stall when the corrections' own sequence, their
  SecOC freshness, counts it as sent (:func:`unlogged_answers`): the replay runs that cycle,
  and the missing answer is one mismatch;
* a SimSync missing from the log whose answer is there is put back (:func:`restore_syncs`);
* where the inputs skip an E2E counter is reported (:func:`input_gaps`): an input only the
  logger lost is one the replay cannot have.

In one process (``--transport virtual``) the kill falls between two cycles and the restarted
gateway reads exactly the frames after its first hello, so these logs replay exactly. Over
two processes, a restarted process may also read frames that reached its socket just before
its first hello; such a log may not replay exactly.
"""

from __future__ import annotations

import bisect
import difflib
import itertools
from collections.abc import Iterable
from dataclasses import dataclass, field

import can

from dbc import e2e
from dbc.codec import (
    Codec,
    Frame,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    SimSync,
)
from dbc.lockstep import wire_cycle
from dbc.secoc import (
    AUTHENTIC_LENGTH,
    Authenticator,
    SecOCSender,
    load_key,
)
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank
from gateway.inputs import INPUT_TYPES
from gateway.node import GatewayNode, gateway_receive_ids
from rda.genuine import (
    foreign_note,
    gateway_restarts,
    is_one_of,
    recover_freshness,
    says_off,
    without_foreign_corrections,
)
from rda.logs import another_run_note, another_run_starts
from rda_base.errors import UsageError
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
    #: the cycles a logged gateway died in, after its status and before its answer
    cut_short: list[int] = field(default_factory=list)
    #: the cycles whose answer the gateway sent but the log lacks (its freshness counts it)
    unlogged: list[int] = field(default_factory=list)
    #: the cycles whose SimSync the log lacks but an answer shows (put back: restore_syncs)
    restored_syncs: list[int] = field(default_factory=list)
    #: the log's GatewayCorrection frames the gateway did not send, left out
    #: (:func:`without_foreign_corrections`)
    foreign: int = 0
    #: where the log's inputs skip E2E counters (:func:`input_gaps`)
    input_gaps: dict[str, list[tuple[int, int]]] = field(default_factory=dict)
    #: the cycles where the gateway's counters start again without a hello
    #: (:func:`unheralded_restarts`)
    unheralded: list[int] = field(default_factory=list)
    #: the cycles whose SimSync is in the log twice in a row (:func:`repeated_syncs`)
    repeated_syncs: list[int] = field(default_factory=list)
    #: where the log starts again (:func:`rda.logs.another_run_starts`)
    again: list[int] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.mismatches and self.compared > 0

    def notes(self) -> list[str]:
        """What the replay found the log to hold beyond the gateway's plain cycles, a line
        each: how it read the gateway's faults, and the frames the log lacks."""
        out = [
            f"cycle {k}: the logged gateway died after its status, before its answer "
            "(killed mid-cycle); replayed up to where it stopped"
            for k in self.cut_short
        ]
        if self.foreign:
            out.append(foreign_note(self.foreign, ", as the actuator leaves them out"))
        if self.restored_syncs:
            out.append(
                f"{len(self.restored_syncs)} SimSyncs missing from the log (cycle "
                f"{_listed(self.restored_syncs)}): the gateway's answers show them; put back"
            )
        if self.unlogged:
            out.append(
                f"{len(self.unlogged)} answers missing from the log (cycle "
                f"{_listed(self.unlogged)}): the corrections' freshness says they were sent; "
                "replayed as run, one mismatch each"
            )
        if self.unheralded:
            out.append(
                f"the gateway says INIT again at cycle {_listed(self.unheralded)} with no OFF "
                "hello before it: a gateway that came back and read a SimSync before its first "
                "hello (over two processes), or a hello the log lost. The replay does not "
                "restart it there, and may differ from there"
            )
        if self.repeated_syncs:
            out.append(
                f"{len(self.repeated_syncs)} SimSyncs twice in a row in the log (cycle "
                f"{_listed(self.repeated_syncs)}): the replayed gateway runs a cycle for each; "
                "if only the logger repeated them, its answers are one cycle off from there"
            )
        if self.again:
            out.append(another_run_note(self.again))
        if self.input_gaps:
            where = "; ".join(
                f"{name} {sum(n for _, n in gaps)} (the first seen at cycle {gaps[0][0]})"
                for name, gaps in self.input_gaps.items()
            )
            out.append(
                f"E2E counter gaps in the log's inputs: {where}. Frames lost or corrupted on "
                "the bus, or a counter that jumped, the gateway saw too; frames only the logger "
                "lost the replay lacks, and its corrections may differ from there"
            )
        return out


def _listed(cycles: list[int], most: int = 5) -> str:
    shown = ", ".join(map(str, cycles[:most]))
    return shown + (", ..." if len(cycles) > most else "")


def _unanswered(frames: list[can.Message], codec: Codec) -> list[tuple[int, int]]:
    """The cycles whose good SimSync no GatewayCorrection in the log answers (none carries its
    cycle, ``GWC_SyncCycle``, before the cycle comes round again 256 cycles on; a late answer
    is an answer), in order, each with its SimSync's place in the log."""
    sync_id, correction_id = codec.frame_id(SimSync), codec.frame_id(GatewayCorrection)
    waiting: dict[int, tuple[int, int]] = {}  # wire cycle -> (cycle, place) not answered yet
    unanswered: list[tuple[int, int]] = []
    for i, msg in enumerate(frames):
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
            waiting[wire_cycle(frame.cycle)] = (frame.cycle, i)
        elif isinstance(frame, GatewayCorrection):
            waiting.pop(frame.sync_cycle, None)
    unanswered.extend(waiting.values())
    return sorted(unanswered)


def restore_syncs(frames: list[can.Message], codec: Codec) -> tuple[list[can.Message], list[int]]:
    """The log with the SimSyncs it lacks put back, and their cycles.

    A GatewayCorrection that answers the cycle after the last SimSync in the log answers a
    SimSync the log lacks (a receiver dropped it): the gateway got it and ran that cycle. It
    went just before the cycle's first gateway frame, with the next E2E counter of the car's
    syncs, and holds nothing but those two numbers, so it can be put back exactly.
    """
    sync_id = codec.frame_id(SimSync)
    outputs = (codec.frame_id(GatewayStatus), codec.frame_id(GatewayCorrection))
    out: list[can.Message] = []
    restored: list[int] = []
    last: tuple[int, int] | None = None  # the last good SimSync: its cycle and E2E counter
    for msg in frames:
        decoded = codec.decode(msg) if is_one_of(msg, (sync_id, outputs[1])) else None
        frame = decoded.frame if decoded is not None and decoded.ok else None
        if isinstance(frame, SimSync) and decoded is not None and decoded.counter is not None:
            last = (frame.cycle, decoded.counter)
        elif (
            isinstance(frame, GatewayCorrection)
            and last is not None
            and frame.sync_cycle == wire_cycle(last[0] + 1)
        ):
            cycle, counter = last[0] + 1, (last[1] + 1) % e2e.COUNTER_MODULO
            at = len(out)
            while at > 0 and is_one_of(out[at - 1], outputs):  # the cycle's status went before it
                at -= 1
            out.insert(at, codec.encode(SimSync(cycle), counter))
            restored.append(cycle)
            last = (cycle, counter)
        out.append(msg)
    return out, restored


def cut_short_cycles(frames: list[can.Message], codec: Codec) -> list[int]:
    """The cycles a logged gateway died in, after its status and before its answer: an
    unanswered SimSync (:func:`_unanswered`) with a GatewayStatus after it and before the
    next SimSync, after which the log has no frame of that gateway. The next gateway frame
    is a restarted gateway's first hello (:func:`rda.genuine.gateway_restarts`), or there is none.

    A gateway that lived on after such a status (its correction lost on the way, or missing
    from the log) is not one of them: its next frames say so.
    """
    sync_id = codec.frame_id(SimSync)
    outputs = (codec.frame_id(GatewayStatus), codec.frame_id(GatewayCorrection))
    unanswered = {k for k, _ in _unanswered(frames, codec)}
    restarts = gateway_restarts(frames, codec)
    found: list[int] = []
    cycle: int | None = None  # the cycle of the last good SimSync, while it is unanswered
    for i, msg in enumerate(frames):
        if msg.is_extended_id:
            continue
        fid = msg.arbitration_id
        if fid == sync_id:
            decoded = codec.decode(msg)
            if decoded is not None and decoded.ok and isinstance(decoded.frame, SimSync):
                cycle = decoded.frame.cycle if decoded.frame.cycle in unanswered else None
        elif fid in outputs and cycle is not None:
            if fid == outputs[0] and not says_off(msg, codec):  # OFF: a hello, not a cycle's
                after = next(
                    (j for j in range(i + 1, len(frames)) if is_one_of(frames[j], outputs)), -1
                )
                if after == -1 or after in restarts:
                    found.append(cycle)
            cycle = None  # a gateway that sent a second frame lived on
    return found


def unlogged_answers(frames: list[can.Message], codec: Codec) -> list[int]:
    """The unanswered cycles (:func:`_unanswered`) whose answer was sent but is missing from
    the log (a receiver that dropped it, a frame lost on the bus): the gateway ran them.

    A GatewayCorrection's own sequence counts the corrections sent: its SecOC freshness
    (byte 4, the low 8 bits), or for an unsecured one its E2E counter (0..15). Between two
    logged corrections of one gateway (no restart between them), if it went up by one more
    than the unanswered cycles between them, every one of those cycles was answered. If it
    went up by one, none was: the gateway did not run them (a stall). Otherwise the log does
    not say which, and they count as not run.
    """
    correction_id = codec.frame_id(GatewayCorrection)
    secured = codec.secured(GatewayCorrection)
    modulo = 1 << 8 if secured else e2e.COUNTER_MODULO

    def sequence(msg: can.Message) -> int:
        return msg.data[AUTHENTIC_LENGTH] if secured else e2e.counter_of(msg.data)

    logged = []
    for i, msg in enumerate(frames):
        if is_one_of(msg, (correction_id,)):
            decoded = codec.decode(msg)
            if decoded is not None and decoded.ok:
                logged.append((i, sequence(msg)))
    unanswered = _unanswered(frames, codec)
    places = [place for _, place in unanswered]
    restarts = sorted(gateway_restarts(frames, codec))
    found: list[int] = []
    for (i0, seq0), (i1, seq1) in itertools.pairwise(logged):
        lo, hi = bisect.bisect_right(places, i0), bisect.bisect_left(places, i1)
        missing = hi - lo
        if missing == 0 or missing >= modulo:
            continue
        if bisect.bisect_right(restarts, i0) != bisect.bisect_left(restarts, i1):
            continue  # another gateway's sequence after the restart
        if (seq1 - seq0 - 1) % modulo == missing:
            found.extend(k for k, _ in unanswered[lo:hi])
    return found


def input_gaps(frames: list[can.Message], codec: Codec) -> dict[str, list[tuple[int, int]]]:
    """Where the log's input frames skip E2E counters: per frame type, the cycle of the last
    SimSync before the frame after the gap (-1 before the first), and how many frames the
    gap holds (1..14; a 15 or a 16 is not seen: the counter comes back to one seen before). A
    frame repeated, its counter the one before it, is not a gap.

    Those frames were lost on the bus, and the gateway did not get them either, or only the
    logger lost them, and the replay cannot have what the gateway had: its corrections may
    then differ from the log's. The log does not say which.
    """
    by_id: dict[int, type[Frame]] = {codec.frame_id(t): t for t in INPUT_TYPES}
    sync_id = codec.frame_id(SimSync)
    last: dict[type[Frame], int] = {}
    cycle: int | None = None
    gaps: dict[str, list[tuple[int, int]]] = {}
    for msg in frames:
        if msg.is_extended_id or (
            msg.arbitration_id not in by_id and msg.arbitration_id != sync_id
        ):
            continue
        decoded = codec.decode(msg)
        if decoded is None or not decoded.ok or decoded.counter is None:
            continue
        if isinstance(decoded.frame, SimSync):
            cycle = decoded.frame.cycle
            continue
        frame_type = decoded.frame_type
        previous = last.get(frame_type)
        last[frame_type] = decoded.counter
        # a counter seen twice in a row is a frame repeated (E2E REPEATED), not 15 lost
        step = 1 if previous is None else (decoded.counter - previous) % e2e.COUNTER_MODULO
        lost = step - 1 if step else 0
        if lost:
            gaps.setdefault(frame_type.__name__, []).append((-1 if cycle is None else cycle, lost))
    return gaps


def unheralded_restarts(
    frames: list[can.Message], codec: Codec, restarts: set[int]
) -> list[int]:
    """The cycles (of the last SimSync before, -1 before the first) where a GatewayStatus
    says INIT after one in a later mode, with no OFF hello of a restart before it
    (``restarts``: :func:`rda.genuine.gateway_restarts`). A gateway is in INIT only after its
    start, so a gateway came back there and read a SimSync before its first hello (over two
    processes, a race: python-can-remote's hub gives its receivers no one order), or the
    log lost its hello."""
    status_id, sync_id = codec.frame_id(GatewayStatus), codec.frame_id(SimSync)
    previous: GatewayMode | None = None
    heralded = False
    cycle = -1
    found: list[int] = []
    for i, msg in enumerate(frames):
        heralded = heralded or i in restarts
        if not is_one_of(msg, (status_id, sync_id)):
            continue
        decoded = codec.decode(msg)
        if decoded is None or not decoded.ok:
            continue
        if isinstance(decoded.frame, SimSync):
            cycle = decoded.frame.cycle
        elif isinstance(decoded.frame, GatewayStatus):
            mode = decoded.frame.mode
            started = previous not in (None, GatewayMode.INIT, GatewayMode.OFF)
            if mode is GatewayMode.INIT and started and not heralded:
                found.append(cycle)
            previous, heralded = mode, False
    return found


def repeated_syncs(frames: list[can.Message], codec: Codec) -> list[int]:
    """The cycles whose SimSync the log holds twice in a row (the same cycle, with nothing
    of the gateway's between them): a frame logged twice, or sent twice."""
    sync_id = codec.frame_id(SimSync)
    outputs = (codec.frame_id(GatewayCorrection), codec.frame_id(GatewayStatus))
    last: int | None = None
    found: list[int] = []
    for msg in frames:
        if is_one_of(msg, outputs):
            last = None  # the gateway answered: a SimSync of that cycle again is a new one
            continue
        if not is_one_of(msg, (sync_id,)):
            continue
        decoded = codec.decode(msg)
        if decoded is None or not decoded.ok or not isinstance(decoded.frame, SimSync):
            continue
        if decoded.frame.cycle == last:
            found.append(last)
        last = decoded.frame.cycle
    return found


def stalled_windows(
    frames: list[can.Message], codec: Codec, ran: Iterable[int] = ()
) -> list[tuple[float, float]]:
    """The cycles whose good SimSync no GatewayCorrection in the log answers
    (:func:`_unanswered`), but for those in ``ran`` (:func:`cut_short_cycles`,
    :func:`unlogged_answers`), as windows ``[START, END)`` of simulated time [s]
    (:class:`dbc.lockstep.Stalls`)."""
    period_s = codec.cycle_time_s(GatewayCorrection)
    skip = set(ran)
    windows: list[tuple[float, float]] = []
    for k, _ in _unanswered(frames, codec):
        if k in skip:
            continue
        if windows and round(windows[-1][1] / period_s) == k:
            windows[-1] = (windows[-1][0], (k + 1) * period_s)
        else:
            windows.append((k * period_s, (k + 1) * period_s))
    return windows


def _ends_with_last_words(frames: list[can.Message], codec: Codec) -> bool:
    """Whether the log's last gateway frame is a GatewayStatus saying OFF: the last words of
    a gateway that was stopped, not killed."""
    status_id, correction_id = codec.frame_id(GatewayStatus), codec.frame_id(GatewayCorrection)
    last = next(
        (m for m in reversed(frames) if m.arbitration_id in (status_id, correction_id)), None
    )
    return last is not None and last.arbitration_id == status_id and says_off(last, codec)


def replay(
    frames: list[can.Message], codec: Codec, bank: ControllerBank, method: Method
) -> ReplayResult:
    sync_id = codec.frame_id(SimSync)
    inputs = set(gateway_receive_ids(codec))
    status_id = codec.frame_id(GatewayStatus)
    correction_id = codec.frame_id(GatewayCorrection)
    outputs = {correction_id, status_id}
    if not any(m.arbitration_id == sync_id for m in frames):
        raise UsageError(
            "the log has no SimSync frames: replay needs a lock-step (--clock sync) run"
        )
    authenticator = Authenticator(load_key())
    frames, foreign = without_foreign_corrections(frames, codec, authenticator)
    frames, restored = restore_syncs(frames, codec)
    cut_short = cut_short_cycles(frames, codec)
    unlogged = unlogged_answers(frames, codec)
    stalls = stalled_windows(frames, codec, [*cut_short, *unlogged])

    def fresh_gateway(start: int) -> GatewayNode:
        """A gateway as one started at ``frames[start]`` (a new process: a fresh law and
        inputs); its SecOC freshness where the log's next correction says it started, and
        its status's alive counter where the log's next status says it stood."""
        first = next((m for m in frames[start:] if m.arbitration_id == correction_id), None)
        freshness = 0
        if first is not None and codec.secured(GatewayCorrection):
            # the MACs are recomputed: start where the logged gateway's freshness started
            freshness = recover_freshness(authenticator, bytes(first.data))
        node = GatewayNode(
            None, codec, ControlLaw(bank, LawConfig(method=method)), FakeClock(),
            secoc=SecOCSender(authenticator, freshness), clock_mode="sync", stalls=stalls,
        )  # fmt: skip
        status = next((m for m in frames[start:] if m.arbitration_id == status_id), None)
        if status is not None and len(status.data) >= 2:
            node.start_status_counter(e2e.counter_of(status.data))
        return node

    node = fresh_gateway(0)
    restarts = gateway_restarts(frames, codec)
    cycles = 0
    pending: list[can.Message] = []
    expected: list[tuple[int | None, can.Message]] = []
    produced: list[tuple[int | None, can.Message]] = []
    synced = False
    for i, msg in enumerate(frames):
        fid = msg.arbitration_id
        if fid in outputs and not msg.is_extended_id:
            if synced and i in restarts:  # a gateway killed and started again: its first hello
                cycles += node.cycles
                node, pending, synced = fresh_gateway(i), [], False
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
            if node.last_sync_cycle in cut_short:  # it died before its answer, the last frame
                out = out[:-1]
            produced.extend((node.last_sync_cycle, m) for m in out)
    last = node.last_sync_cycle or 0
    if _ends_with_last_words(frames, codec):  # a gateway killed for good has none
        produced.extend((last, m) for m in node.shutdown_frames((last + 1) * node.period_s))
    result = ReplayResult(
        compared=len(expected), cycles=cycles + node.cycles, cut_short=cut_short,
        unlogged=unlogged, restored_syncs=restored, input_gaps=input_gaps(frames, codec),
        foreign=len(foreign), unheralded=unheralded_restarts(frames, codec, restarts),
        repeated_syncs=repeated_syncs(frames, codec), again=another_run_starts(frames, codec),
    )  # fmt: skip
    result.mismatches = _differences(expected, produced)
    return result


def _key(msg: can.Message) -> tuple[int, bool, int, bytes]:
    return msg.arbitration_id, msg.is_extended_id, msg.dlc, bytes(msg.data)


def _differences(
    expected: list[tuple[int | None, can.Message]], produced: list[tuple[int | None, can.Message]]
) -> list[Mismatch]:
    """The logged and the replayed frames, aligned as a diff is (difflib), so that one frame
    missing or extra is one mismatch, not every frame after it: each frame of a replaced run
    against its counterpart, a frame only in the log or only in the replay against none."""
    matcher = difflib.SequenceMatcher(
        None, [_key(m) for _, m in expected], [_key(m) for _, m in produced], autojunk=False
    )
    out: list[Mismatch] = []
    for tag, i1, i2, j1, j2 in matcher.get_opcodes():
        if tag == "equal":
            continue
        for n in range(max(i2 - i1, j2 - j1)):
            exp = expected[i1 + n] if i1 + n < i2 else None
            got = produced[j1 + n] if j1 + n < j2 else None
            cycle = (exp or got or (None, None))[0]
            out.append(
                Mismatch(min(i1 + n, i2), cycle, exp[1] if exp else None, got[1] if got else None)
            )
    return out
