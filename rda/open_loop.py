"""Open-loop replay of a recorded wall-clock drive (openpilot's process replay, for our ECU).

A wall-clock log (``rda run --clock wall``, or candump of a test bench's drive) has no
SimSync frames: the gateway that recorded it ran on its own monotonic clock. This module runs
the gateway's own code over the log's input frames, exactly as the live node does it
(:meth:`gateway.node.GatewayNode.on_frame` per received frame, :meth:`GatewayNode.cycle` per
period), but with a fake clock: as fast as it can, and open loop (the corrections it computes
do not reach the car; the car's frames are the recorded ones).

The grid
    Cycle ``k`` runs at log time ``t_k = t0 + k * period`` (100 Hz). It latches every input
    frame stamped before ``t_k``, received at ``t_k``: the live gateway
    (:meth:`GatewayNode.run_wall`) drains its bus right before each cycle and stamps each
    frame with its clock then, so the time a frame waited for the cycle is in none of its
    ages (the input timeouts, the camera's age that aligns the DDE, eq. 15). A frame that
    arrived during a live cycle waits for the next one in both. ``t0`` puts the grid in phase
    with the recorded gateway: the median phase of its logged corrections (a correction is
    logged right after the cycle that made it). A log without corrections starts its grid at
    its first frame.

Comparing (:func:`compare`)
    Each logged correction is paired with the replayed cycle of its grid period (a live cycle
    runs at its deadline or later, so a late one keeps its own period). Its inputs are
    "the same" when the latest frame of each input stamped before the logged correction is
    the latest one stamped before the replayed cycle: the two gateways latched the same frames.
    A pair with an input stamped just before the logged correction (within a guard, 1 ms by
    default) is *uncertain*, since that frame may have reached the live gateway after it read
    its bus; it counts as not the same.
    The live gateway's cycle instants jitter (wake-up latency, load), so a frame that arrived
    close to a deadline can fall on either side: then, and from then on while the law's
    states remember it, the two differ. While every cycle so far latched the same frames
    (:attr:`Comparison.same_history`) the corrections are the same bit for bit: the same code
    on the same inputs. The history also ends where the recorded gateway was switched off
    (its GatewayStatus turns OFF with reason DISABLED: the driver's switch, or the node's stop
    event, on which it fades its correction out): that switch is an input no log holds. As a
    spontaneous status may wait for ``GenMsgDelayTime``, the cycles that status may have
    been late by are left out too.

Several logs at once, locally or on Dask, and the files ``--out`` writes:
:mod:`rda.replay_jobs`.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from dbc.codec import Codec, GatewayCorrection, GatewayMode, GatewayStatus, ModeReason, SimSync
from gateway.inputs import INPUT_TYPES
from rda_base.errors import LogError

__all__ = [
    "Comparison",
    "CycleRecord",
    "OpenLoopResult",
    "RawFrame",
    "ReplayOptions",
    "compare",
    "open_loop",
]

#: pairing a logged correction with its cycle: one stamped up to this fraction of a period
#: before the grid point still belongs to it (the grid is at the *median* live phase)
_EARLY_FRACTION = 0.1
#: see :func:`compare`: longer than a cycle's own work (~0.1 ms) plus a bus's usual latency
DEFAULT_GUARD_S = 1e-3
#: a frame as plain data (picklable, small): (timestamp, arbitration_id, data)
RawFrame = tuple[float, int, bytes]


@dataclass(frozen=True)
class ReplayOptions:
    """What the replayed gateway runs: the method and controller bank of the recorded one."""

    method: str = "proposed"
    controller: str | None = None  #: controller bank JSON (None: the packaged bank)
    dbc: str | None = None  #: DBC file (None: the packaged one)


@dataclass(frozen=True)
class CycleRecord:
    """One replayed cycle."""

    t_s: float  #: log time of the cycle
    correction_rad: float  #: as sent on the wire (decoded back, so CAN-quantised)
    active: bool  #: ``GWC_Active``
    mode: GatewayMode
    latched: tuple[int, ...]  #: log index of the latest input frame of each type, -1: none


@dataclass
class Comparison:
    """The replayed corrections against the logged ones (see the module docstring).

    Angles in rad. ``*_active`` counts are cycles whose correction is non-zero with
    ``GWC_Active = 1`` (the gateway's ACTIVE mode).
    """

    paired: int = 0  #: logged corrections paired with a replayed cycle
    same_inputs: int = 0  #: ... of which latched the same input frames
    uncertain: int = 0  #: ... of which an input arrived within the guard (see :func:`compare`)
    same_history: int = 0  #: leading pairs whose every cycle so far latched the same frames
    identical: int = 0  #: pairs with bit-identical corrections
    identical_same_inputs: int = 0  #: ... among those with the same inputs
    mismatched_in_history: int = 0  #: different corrections within ``same_history`` (a bug)
    max_abs_diff_rad: float = 0.0
    max_abs_diff_same_inputs_rad: float = 0.0
    peak_logged_rad: float = 0.0  #: the largest logged correction, for scale
    logged_active: int = 0  #: logged corrections that correct (GWC_Active, a non-zero angle)
    replayed_active: int = 0  #: replayed cycles that correct, over the whole replay

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class OpenLoopResult:
    """A replayed log: per-cycle records, the frames the gateway would have sent, and the log
    with the recorded gateway's frames replaced by those (``merged``, time-ordered)."""

    name: str
    #: "wall" (open loop), "sync" (lock-step, bit-exact check), "error" (the log could not be
    #: replayed) or "lost" (its worker went away first: :func:`rda.replay_jobs.replay_many`)
    kind: str
    cycles: list[CycleRecord] = field(default_factory=list)
    sent: list[RawFrame] = field(default_factory=list)
    merged: list[RawFrame] = field(default_factory=list)
    mode_cycles: dict[str, int] = field(default_factory=dict)
    comparison: Comparison | None = None
    #: lock-step logs: the bit-exact replay's verdict
    bit_exact: bool | None = None
    compared_frames: int = 0
    mismatches: int = 0
    #: lock-step logs: what the replay read in the log (:meth:`rda.replay.ReplayResult.notes`)
    notes: list[str] = field(default_factory=list)
    grid_t0_s: float | None = None  #: the grid's origin (log time), open loop only

    @property
    def replayed(self) -> bool:
        """False for a log that was not replayed ("error", "lost"): its notes say why."""
        return self.kind not in ("error", "lost")


def _raw(msg: can.Message) -> RawFrame:
    return (float(msg.timestamp), int(msg.arbitration_id), bytes(msg.data))


def to_message(raw: RawFrame) -> can.Message:
    """A :data:`RawFrame` back as a ``can.Message``."""
    ts, fid, data = raw
    return can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False)


def _grid_t0(correction_times: Sequence[float], period_s: float) -> float | None:
    """The grid origin in phase with the logged corrections: the first one's time moved by
    the median phase of all of them (robust to a few late cycles)."""
    if not correction_times:
        return None
    first = correction_times[0]
    residuals = sorted(
        (t - first) - round((t - first) / period_s) * period_s for t in correction_times
    )
    return first + residuals[len(residuals) // 2]


def open_loop(
    frames: Sequence[can.Message],
    codec: Codec,
    options: ReplayOptions = ReplayOptions(),  # frozen: a safe default
    name: str = "log",
) -> OpenLoopResult:
    """Run the gateway open loop over a wall-clock log's input frames on a 100 Hz grid.

    Raises
    ------
    LogError
        The log is a lock-step one (it has SimSync frames), or holds no input frames.
    """
    from gateway.node import build_gateway
    from timing.clock import FakeClock

    sync_id = codec.frame_id(SimSync)
    corr_id = codec.frame_id(GatewayCorrection)
    status_id = codec.frame_id(GatewayStatus)
    input_ids = [codec.frame_id(t) for t in INPUT_TYPES]
    if any(m.arbitration_id == sync_id for m in frames):
        raise LogError(f"{name}: has SimSync frames: a lock-step log, replayed bit-exactly")
    ordered = sorted(frames, key=lambda m: m.timestamp)  # stable: log order within a stamp
    inputs = [(i, m) for i, m in enumerate(ordered) if m.arbitration_id in input_ids]
    if not inputs:
        raise LogError(
            f"{name}: expected gateway input frames (IDs "
            f"{', '.join(f'0x{i:03X}' for i in input_ids)}), but the log has none"
        )
    node = build_gateway(
        None, codec, method=options.method, controller=options.controller, clock=FakeClock()
    )
    period = node.period_s
    logged = [m.timestamp for m in ordered if m.arbitration_id == corr_id]
    t0 = _grid_t0(logged, period)
    if t0 is None:
        t0 = ordered[0].timestamp
    t_end = max(logged[-1] if logged else -math.inf, inputs[-1][1].timestamp)
    result = OpenLoopResult(name=name, kind="wall", grid_t0_s=t0)
    latest = dict.fromkeys(input_ids, -1)
    sent: list[RawFrame] = []
    j = 0
    k = 0
    while True:
        t_k = t0 + k * period
        if t_k > t_end + 1e-9:
            break
        while j < len(inputs) and inputs[j][1].timestamp < t_k:
            index, msg = inputs[j]
            node.on_frame(msg, t_k)  # received when drained, as in run_wall
            latest[msg.arbitration_id] = index
            j += 1
        out = node.cycle(t_k)
        correction = codec.decode(out[0])
        assert correction is not None and isinstance(correction.frame, GatewayCorrection)
        result.cycles.append(
            CycleRecord(
                t_k,
                correction.frame.delta_correction_rad,
                correction.frame.active,
                node.mode,
                tuple(latest[fid] for fid in input_ids),
            )
        )
        # stamped to the microsecond, as a candump log keeps them
        sent.extend((round(t_k, 6), m.arbitration_id, bytes(m.data)) for m in out)
        k += 1
    t_last = round(t0 + (k - 1) * period, 6)
    sent.extend((t_last, m.arbitration_id, bytes(m.data)) for m in node.shutdown_frames(t_last))
    result.sent = sent
    result.mode_cycles = {m.name: n for m, n in node.mode_cycles.items() if n}
    others = [_raw(m) for m in ordered if m.arbitration_id not in (corr_id, status_id)]
    result.merged = sorted(others + sent, key=lambda f: f[0])
    return result


def _is_active(correction_rad: float, active: bool) -> bool:
    return active and correction_rad != 0.0


def _switched_off_at(
    ordered: Sequence[can.Message], codec: Codec, last_words: can.Message | None
) -> float | None:
    """When the logged gateway reported being switched off: the first GatewayStatus with mode
    OFF and reason DISABLED after one with another mode, before its ``last_words`` (whose own
    status says OFF too); None if it never was."""
    status_id = codec.frame_id(GatewayStatus)
    end_s = last_words.timestamp if last_words is not None else math.inf
    was_on = False
    for m in ordered:
        if m.arbitration_id != status_id or m.timestamp >= end_s:
            continue
        dec = codec.decode(m)
        if dec is None or not dec.ok or not isinstance(dec.frame, GatewayStatus):
            continue
        off = dec.frame.mode == GatewayMode.OFF and dec.frame.reason == ModeReason.DISABLED
        if off and was_on:
            return float(m.timestamp)
        was_on = was_on or dec.frame.mode != GatewayMode.OFF
    return None


def _last_words(ordered: Sequence[can.Message], codec: Codec) -> can.Message | None:
    """The logged gateway's zero correction on shutdown (followed by a status with mode OFF),
    which answers no cycle; None if the log has none."""
    corr_id = codec.frame_id(GatewayCorrection)
    status_id = codec.frame_id(GatewayStatus)
    last = next((m for m in reversed(ordered) if m.arbitration_id == corr_id), None)
    status = next((m for m in reversed(ordered) if m.arbitration_id == status_id), None)
    if last is None or status is None or status.timestamp < last.timestamp:
        return None
    dec = codec.decode(status)
    if dec is None or not isinstance(dec.frame, GatewayStatus) or dec.frame.mode != GatewayMode.OFF:
        return None
    return last


def compare(
    frames: Sequence[can.Message],
    result: OpenLoopResult,
    codec: Codec,
    guard_s: float = DEFAULT_GUARD_S,
) -> Comparison:
    """The replayed corrections against the logged ones (see the module docstring).

    ``guard_s``: an input stamped less than this before a logged correction may or may not
    have reached the live gateway before it drained its bus (the cycle's own time, and the
    transport's latency: a hub stamps frames before it forwards them); such a pair is
    *uncertain* and counts as not having the same inputs.
    """
    corr_id = codec.frame_id(GatewayCorrection)
    input_ids = [codec.frame_id(t) for t in INPUT_TYPES]
    ordered = sorted(frames, key=lambda m: m.timestamp)
    stamps: dict[int, list[float]] = {fid: [] for fid in input_ids}
    indexes: dict[int, list[int]] = {fid: [] for fid in input_ids}
    for i, m in enumerate(ordered):
        if m.arbitration_id in stamps:
            stamps[m.arbitration_id].append(m.timestamp)
            indexes[m.arbitration_id].append(i)

    def latched_before(t_s: float) -> tuple[int, ...]:
        out = []
        for fid in input_ids:
            n = bisect.bisect_left(stamps[fid], t_s)
            out.append(indexes[fid][n - 1] if n else -1)
        return tuple(out)

    def arrived_within_guard(t_s: float) -> bool:
        for fid in input_ids:
            n = bisect.bisect_left(stamps[fid], t_s)
            if n and stamps[fid][n - 1] >= t_s - guard_s:
                return True
        return False

    cmp = Comparison()
    cycles = result.cycles
    t0 = result.grid_t0_s
    cmp.replayed_active = sum(_is_active(c.correction_rad, c.active) for c in cycles)
    if not cycles or t0 is None:
        return cmp
    period = cycles[1].t_s - cycles[0].t_s if len(cycles) > 1 else 0.01
    # the first cycle that may have run switched off (the status says so up to a gap late)
    last_words = _last_words(ordered, codec)
    off_s = _switched_off_at(ordered, codec, last_words)
    late_cycles = max(1, round(codec.delay_time_s(GatewayStatus) / period)) - 1
    off_k = (
        math.floor((off_s - t0) / period + _EARLY_FRACTION) - late_cycles
        if off_s is not None
        else math.inf
    )
    in_history = True
    previous_k = -1
    for m in ordered:
        if m.arbitration_id != corr_id or m is last_words:
            continue
        dec = codec.decode(m)
        if dec is None or not dec.ok or not isinstance(dec.frame, GatewayCorrection):
            continue
        logged = dec.frame
        cmp.logged_active += _is_active(logged.delta_correction_rad, logged.active)
        cmp.peak_logged_rad = max(cmp.peak_logged_rad, abs(logged.delta_correction_rad))
        # The live cycle k runs at its deadline t_k or later (never much before: the grid is
        # in phase with the typical cycle), so a late cycle still belongs to its own k.
        k = math.floor((m.timestamp - t0) / period + _EARLY_FRACTION)
        if not 0 <= k < len(cycles):
            in_history = False
            continue
        cycle = cycles[k]
        cmp.paired += 1
        uncertain = arrived_within_guard(m.timestamp)
        cmp.uncertain += uncertain
        same = not uncertain and latched_before(m.timestamp) == cycle.latched
        # a skipped live cycle (an overrun), a repeated pairing or the switch-off breaks the
        # history too
        in_history = in_history and same and k == previous_k + 1 and k < off_k
        previous_k = k
        diff = abs(logged.delta_correction_rad - cycle.correction_rad)
        equal = (logged.delta_correction_rad, logged.active) == (cycle.correction_rad, cycle.active)
        cmp.max_abs_diff_rad = max(cmp.max_abs_diff_rad, diff)
        cmp.identical += equal
        if same:
            cmp.same_inputs += 1
            cmp.identical_same_inputs += equal
            cmp.max_abs_diff_same_inputs_rad = max(cmp.max_abs_diff_same_inputs_rad, diff)
        if in_history:
            cmp.same_history += 1
            cmp.mismatched_in_history += not equal
    return cmp
