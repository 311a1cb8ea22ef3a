"""``rda bench``: the project's performance figures, measured in one run, as one table.

Each ``measure_*`` function measures one group of figures and returns plain numbers; the
command (:mod:`rda.commands.bench`) runs them in turn and prints the table or JSON. Nothing
here judges: the targets of issue 10 are printed next to the figures, and tests check only
that the figures are there and consistent, never how fast this machine is.

Figures (all from this process unless said):

``cycle_us_p50``, ``cycle_us_p99``
    The gateway's whole cycle, as :meth:`gateway.node.GatewayNode.run_wall` runs it: hand the
    four latest inputs to ``on_frame`` (decode + E2E + latch), ``cycle`` (freshness, the law,
    encode + E2E) and ``send`` to a bus (an in-memory :class:`can.BusABC` that keeps nothing).
    Timed one cycle at a time.
``codec_floor_us_p50``
    That cycle's cantools calls alone: four ``Message.decode_simple`` and the correction's
    ``Message.encode`` (plus the status every 10th cycle), on the same payloads.
``lateness_us_p99``, ``bare_loop_lateness_us_p99``
    How late each cycle of a 100 Hz loop on absolute deadlines (:class:`RateKeeper`) wakes:
    the real gateway loop (:meth:`GatewayNode.run_wall`: drain, cycle, send) on a bus whose
    inputs fall due every period (:class:`FeedBus`), and a bare loop that only sleeps to the
    same deadlines, one after the other in the same run.
``cycles_in_60_s``
    Cycles the wall-clock gateway ran in 60 s of its clock (6000 when it never drifts nor
    skips); ``cycles_seconds`` says how long it ran, if not 60 (then the key is null). A
    deadline that has passed is skipped, never caught up (:class:`RateKeeper`), so cycles
    plus ``measured.overruns`` is 6000 when the grid does not drift; the overruns are told
    apart by cause (``overruns_woken_late``: the process was woken later than its work took,
    the machine's doing; ``overruns_work``: the cycle's own work ran long), beside the
    largest lateness of either loop (``lateness_us_max``, ``bare_loop_lateness_us_max``) and
    the bare loop's own skips (``bare_loop_overruns``).
``sync_speedup_inprocess``, ``sync_speedup_two_process``
    Simulated over wall time of a lock-step run (:func:`rda.orchestrate.run`): both nodes in
    this process on ``virtual``, and as two processes over the remote hub.
``campaign_vehicle_seconds_per_s``, ``campaign_speedup_vs_python_control``
    :mod:`rda.bench_campaign`: a ``fig10`` / ``proposed`` campaign of ``campaign_vehicles``
    on every core, and the same closed loop run with python-control (its docstring says
    what that loop holds).
``node_start_s``
    From spawning ``rda gateway --clock sync`` on a hub until its first GatewayStatus hello
    arrives: the whole start-up (interpreter, imports, DBC, controller bank, bus).
``also``: ``cycle_pieces_us``, ``codec_floor_pieces_us``
    The cycle by piece, and the floor's decodes and encodes (:func:`measure_cycle_pieces`).
``also``: ``library_floor_us_p50``, ``library_floor_over_codec_floor``
    Every library call of the cycle alone, the project's logic left out
    (:func:`measure_library_floor`): the least the cycle could cost with these libraries.
``also``: ``nodes_us_per_period``, ``thread_round_trip_us``, ``sync_inprocess_ceiling``
    The floor under a lock-step period (:func:`measure_lockstep_floor`).
``also``: ``node_start_forked_s``, ``zygote_preload_s``
    The same, for a gateway forked from a :class:`rda.zygote.Zygote` (as ``rda run`` and the
    HIL tests start nodes): from the spawn request to the hello. And how long the zygote took
    to be ready, paid once per ``rda run`` or test session: its imports, less what this
    process had imported before it forked (in ``rda bench``, nearly all). None when no
    zygote can start here (``RDA_ZYGOTE=0``, or a thread running).
"""

from __future__ import annotations

import math
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import can

import rda_base.compiled
from timing import GATEWAY_PERIOD_S

if TYPE_CHECKING:
    from rda.zygote import Zygote

__all__ = [
    "KEYS",
    "TARGETS",
    "BenchConfig",
    "FeedBus",
    "NullBus",
    "lockstep_without_bus",
    "measure_cycle",
    "measure_cycle_pieces",
    "measure_lateness",
    "measure_law",
    "measure_library_floor",
    "measure_lockstep_floor",
    "measure_node_start",
    "measure_node_start_forked",
    "measure_sync_speedup",
    "percentile",
    "run_bench",
]


#: every key of the table, in its order
KEYS = (
    "cycle_us_p50",
    "cycle_us_p99",
    "codec_floor_us_p50",
    "cycle_over_codec_floor",
    "lateness_us_p99",
    "bare_loop_lateness_us_p99",
    "lateness_ratio_p99",
    "cycles_in_60_s",
    "sync_speedup_inprocess",
    "sync_speedup_two_process",
    "campaign_vehicle_seconds_per_s",
    "campaign_speedup_vs_python_control",
    "node_start_s",
)

#: issue 10's targets on the project's 2-core machine: (comparison, value)
TARGETS: dict[str, tuple[str, float]] = {
    "cycle_us_p50": ("<=", 30.0),
    "cycle_over_codec_floor": ("<=", 1.5),
    "lateness_ratio_p99": ("<=", 1.5),
    "cycles_in_60_s": ("6000 +-", 1.0),
    "sync_speedup_inprocess": (">=", 100.0),
    "sync_speedup_two_process": (">=", 10.0),
    "campaign_speedup_vs_python_control": (">=", 500.0),
    "node_start_s": ("<=", 1.0),
}


@dataclass(frozen=True)
class BenchConfig:
    """How much of each figure to measure (the defaults give the README's table)."""

    cycles: int = 20_000  #: in-process gateway cycles timed
    cycles_seconds: float = 60.0  #: wall-clock gateway run [s]
    bare_seconds: float = 20.0  #: bare sleep loop on the same deadlines [s]
    sync_runs: int = 3  #: lock-step runs per transport (median)
    sync_scenario: str = "fig10"
    sync_duration_s: float | None = None  #: simulated time of each (None: the scenario's)
    start_runs: int = 3  #: node start-ups timed (median)
    campaign_vehicles: int = 10_000  #: vehicles of the timed campaign
    python_control_runs: int = 3  #: python-control runs timed (median)
    floor_periods: int = 1500  #: lock-step periods of the floor (fig10's 15 s)


def percentile(values: Sequence[float], q: float) -> float:
    """The ``q``-th percentile (0..100) by linear interpolation, as numpy's default."""
    if not values:
        return math.nan
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100.0
    lo = math.floor(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


class NullBus(can.BusABC):
    """A bus that accepts every frame and keeps none: the cost of handing frames over."""

    def __init__(self, channel: Any = None, **kwargs: Any) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel_info = "null"
        self.sent = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent += 1

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def _input_frames(codec: Any, n: int) -> list[list[can.Message]]:
    """``n`` cycles of the gateway's four inputs, encoded with running counters: the car
    outside the safe limit, so the controller works every cycle."""
    from dbc.codec import ActuatorState, ActuatorStatus, CameraLane, SteeringAngle, VehicleSpeed
    from dbc.e2e import Counter

    counters = [Counter() for _ in range(4)]
    out = []
    for i in range(n):
        y = 4.0 + 0.5 * math.sin(0.01 * i)
        frames = (
            SteeringAngle(0.001),
            CameraLane(y, 45.0),
            VehicleSpeed(25.0),
            ActuatorStatus(-0.002, ActuatorState.ACTIVE),
        )
        out.append([codec.encode(f, c.next()) for f, c in zip(frames, counters, strict=True)])
    return out


def measure_cycle(cycles: int) -> dict[str, float]:
    """``cycle_us_p50/p99`` and ``codec_floor_us_p50`` (see the module docstring)."""
    from dbc.codec import Codec, GatewayMode
    from gateway.node import build_gateway
    from timing.clock import FakeClock

    codec = Codec.default()
    bus = NullBus()
    try:
        node = build_gateway(bus, codec, clock=FakeClock())
        per_cycle = _time_cycles(node, _input_frames(codec, 1024), cycles)
    finally:
        bus.shutdown()
    assert node.mode_cycles[GatewayMode.ACTIVE] > 0, "the bench must exercise the law"
    floor = _time_codec_floor(codec, _input_frames(codec, 1024), cycles, node.status_every)
    return {
        "cycle_us_p50": percentile(per_cycle, 50),
        "cycle_us_p99": percentile(per_cycle, 99),
        "codec_floor_us_p50": percentile(floor, 50),
    }


def _time_cycles(node: Any, pre: list[list[can.Message]], cycles: int) -> list[float]:
    period = node.period_s
    perf = time.perf_counter_ns
    per_cycle: list[float] = []
    warmup = min(200, cycles)
    for i in range(cycles + warmup):
        frames = pre[i % 1024]
        t = i * period
        t0 = perf()
        for msg in frames:
            node.on_frame(msg, t)
        node.send(node.cycle(t))
        dt = perf() - t0
        if i >= warmup:
            per_cycle.append(dt / 1000.0)
    return per_cycle


def _cantools_messages(codec: Any, inputs: Sequence[can.Message]) -> tuple[list[Any], Any, Any]:
    """The cantools calls of the floors: each input's ``decode_simple``, and the correction's
    and the status's messages (their ``encode``)."""
    from dbc.codec import GatewayCorrection, GatewayStatus

    db = codec.database
    decoders = [db.get_message_by_frame_id(m.arbitration_id).decode_simple for m in inputs]
    corr = db.get_message_by_name("GatewayCorrection")
    status = db.get_message_by_name("GatewayStatus")
    assert codec.frame_id(GatewayCorrection) == corr.frame_id
    assert codec.frame_id(GatewayStatus) == status.frame_id
    return decoders, corr, status


def _time_codec_floor(
    codec: Any,
    pre: list[list[can.Message]],
    cycles: int,
    status_every: int,
    part: Literal["both", "decode", "encode"] = "both",
) -> list[float]:
    """The cantools floor: the cycle's decodes and encodes on the same payloads, alone (or
    only the decodes, or only the encodes)."""
    perf = time.perf_counter_ns
    warmup = min(200, cycles)
    decoders, corr, status = _cantools_messages(codec, pre[0])
    corr_signals = {s.name: 0 for s in corr.signals}
    status_signals = {s.name: 0 for s in status.signals}
    floor: list[float] = []
    for i in range(cycles + warmup):
        payloads = [bytes(m.data) for m in pre[i % 1024]]
        t0 = perf()
        if part != "encode":
            for decode, payload in zip(decoders, payloads, strict=True):
                decode(payload, decode_choices=False)
        if part != "decode":
            corr.encode(corr_signals, scaling=True, strict=False)
            if i % status_every == 0:
                status.encode(status_signals, scaling=True, strict=False)
        dt = perf() - t0
        if i >= warmup:
            floor.append(dt / 1000.0)
    return floor


def measure_cycle_pieces(cycles: int) -> dict[str, dict[str, float]]:
    """The cycle of :func:`measure_cycle` by piece, each timed alone on its own gateway (the
    median of ``cycles`` [us]), to say where the cycle's time beyond the codec floor goes.

    ``cycle_pieces_us``: ``decode`` (the four :meth:`Codec.decode`: cantools, the E2E CRC,
    the frame), ``latch`` (the four :meth:`GatewayInputs.update`: the E2E state machines and
    the plausibility checks), ``ecu`` (:meth:`GatewayEcu.cycle`: freshness, the law, the mode
    machine and the limits), ``encode`` (the correction's :meth:`Codec.encode`, and the
    status's every ``status_every``-th cycle, averaged), ``secoc`` (the correction's MAC).
    What they leave of ``cycle_us_p50`` is the node's bookkeeping and the hand-off to the bus.
    ``codec_floor_pieces_us``: the floor's ``decode`` and ``encode`` alone, as
    ``codec_floor_us_p50`` times them.
    """
    from dbc.codec import Codec, Faults, GatewayCorrection, GatewayStatus
    from dbc.e2e import Counter
    from dbc.secoc import AUTHENTIC_LENGTH
    from gateway.node import build_gateway
    from timing.clock import FakeClock

    codec = Codec.default()
    pre = _input_frames(codec, 1024)
    bus = NullBus()
    try:
        node = build_gateway(bus, codec, clock=FakeClock())
    finally:
        bus.shutdown()
    perf = time.perf_counter_ns
    warmup = min(200, cycles)
    names = ("decode", "latch", "ecu", "encode", "secoc")
    took: dict[str, list[float]] = {name: [] for name in names}
    counter, status_counter = Counter(), Counter()
    for i in range(cycles + warmup):
        t_s = i * node.period_s
        t0 = perf()
        decoded = [codec.decode(msg) for msg in pre[i % 1024]]
        t1 = perf()
        for d in decoded:
            if d is not None:
                node.inputs.update(d, t_s)
        t2 = perf()
        out = node.ecu.cycle(t_s)
        t3 = perf()
        msg = codec.encode(GatewayCorrection(out.correction_rad, out.active, 0), counter.next())
        if i % node.status_every == 0:
            status = GatewayStatus(out.mode, Faults(0), 0, 0.0, out.reason)
            codec.encode(status, status_counter.next())
        t4 = perf()
        node.secoc.secure(msg.data[:AUTHENTIC_LENGTH])
        t5 = perf()
        if i >= warmup:
            for name, dt in zip(names, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4), strict=True):
                took[name].append(dt / 1000.0)
    floor = {
        part: statistics.median(_time_codec_floor(codec, pre, cycles, node.status_every, part))
        for part in ("decode", "encode")
    }
    return {
        "cycle_pieces_us": {name: statistics.median(took[name]) for name in names},
        "codec_floor_pieces_us": floor,
    }


def measure_library_floor(cycles: int) -> dict[str, float]:
    """Every library call the gateway's cycle makes, and nothing else, on the same payloads:
    what the cycle would cost if all of the project's own logic cost nothing.

    Per cycle: for each of the four inputs, python-can's payload copied to ``bytes``,
    cantools' ``decode_simple`` and the E2E CRC (autosar-e2e's C call over the slice and the
    Data ID byte); the correction's cantools ``encode``, its CRC, its AES-CMAC
    (cryptography: a copy of the keyed context, ``update``, ``finalize``) and the
    :class:`dbc.can_frame.CanFrame` (a ``can.Message``); the status's ``encode``, CRC and
    frame every ``status_every``-th cycle. Left out, as the project's own: the E2E state
    machines, the plausibility checks, the law, the mode machine and the limits.

    ``library_floor_us_p50``, and ``library_floor_over_codec_floor``: how far above the
    codec floor (``codec_floor_us_p50``, timed here again beside it) the cycle must stay.
    """
    from cryptography.hazmat.primitives import cmac
    from cryptography.hazmat.primitives.ciphers import algorithms
    from e2e.crc import calculate_crc8_h2f

    from dbc.can_frame import CanFrame
    from dbc.codec import Codec, GatewayCorrection, GatewayStatus
    from dbc.secoc import DEVELOPMENT_KEY
    from gateway.inputs import INPUT_TYPES
    from gateway.node import build_gateway
    from timing.clock import FakeClock

    codec = Codec.default()
    bus = NullBus()
    try:  # its status_every, as the cycle's gateway has it
        status_every = build_gateway(bus, codec, clock=FakeClock()).status_every
    finally:
        bus.shutdown()
    pre = _input_frames(codec, 1024)
    decoders, corr, status = _cantools_messages(codec, pre[0])
    id_byte = [bytes((codec.data_ids(t)[0],)) for t in INPUT_TYPES]  # _input_frames' order
    corr_signals = {sig.name: 0 for sig in corr.signals}
    status_signals = {sig.name: 0 for sig in status.signals}
    corr_id, status_id = codec.frame_id(GatewayCorrection), codec.frame_id(GatewayStatus)
    corr_byte = bytes((codec.data_ids(GatewayCorrection)[0],))
    status_byte = bytes((codec.data_ids(GatewayStatus)[0],))
    keyed = cmac.CMAC(algorithms.AES(DEVELOPMENT_KEY))
    prefix = bytes(2)
    perf = time.perf_counter_ns
    warmup = min(200, cycles)
    took: list[float] = []
    for i in range(cycles + warmup):
        frames = pre[i % 1024]
        t0 = perf()
        for msg, decode, one in zip(frames, decoders, id_byte, strict=True):
            payload = bytes(msg.data)
            decode(payload, decode_choices=False)
            calculate_crc8_h2f(payload[1:] + one)
        data = bytearray(corr.encode(corr_signals, scaling=True, strict=False))
        calculate_crc8_h2f(bytes(data[1:4]) + corr_byte)
        context = keyed.copy()
        context.update(prefix + bytes(data[:4]) + i.to_bytes(8, "big"))
        context.finalize()
        CanFrame(arbitration_id=corr_id, data=data, is_extended_id=False, dlc=8)
        if i % status_every == 0:
            sdata = bytearray(status.encode(status_signals, scaling=True, strict=False))
            calculate_crc8_h2f(bytes(sdata[1:]) + status_byte)
            CanFrame(arbitration_id=status_id, data=sdata, is_extended_id=False, dlc=8)
        dt = perf() - t0
        if i >= warmup:
            took.append(dt / 1000.0)
    floor = _time_codec_floor(codec, pre, cycles, status_every)
    library_us, floor_us = percentile(took, 50), percentile(floor, 50)
    return {
        "library_floor_us_p50": library_us,
        "library_floor_over_codec_floor": library_us / floor_us,
    }


class _RecordingClock:
    """The monotonic clock, recording each ``sleep_until``: when it was called (the cycle's
    work done), the deadline, and how late it returned."""

    def __init__(self) -> None:
        from timing.clock import MonotonicClock

        self._clock = MonotonicClock()
        self.lateness_s: list[float] = []
        self.called_s: list[float] = []
        self.deadlines_s: list[float] = []

    def monotonic(self) -> float:
        return time.monotonic()

    def sleep_until(self, deadline_s: float) -> None:
        self.called_s.append(time.monotonic())
        self.deadlines_s.append(deadline_s)
        self._clock.sleep_until(deadline_s)
        self.lateness_s.append(time.monotonic() - deadline_s)

    def skips_woken_late(self, period_s: float) -> int:
        """Deadlines the loop skipped after a wake-up that came later than the cycle's work
        then took: the machine's doing (the process was not run). The other skips are the
        loop's own."""
        woken_late = 0
        for i in range(1, len(self.deadlines_s)):
            missed = round((self.deadlines_s[i] - self.deadlines_s[i - 1]) / period_s) - 1
            woke_s = self.deadlines_s[i - 1] + self.lateness_s[i - 1]
            if missed > 0 and self.lateness_s[i - 1] >= self.called_s[i] - woke_s:
                woken_late += missed
        return woken_late


class FeedBus(NullBus):
    """The car's side without a second thread or process: the four inputs fall due every
    period, half a period off the gateway's grid, and ``recv`` hands out those that are due.
    (A car thread in the same process costs both loops milliseconds of GIL hand-over.)"""

    def __init__(self, codec: Any, period_s: float, phase_s: float) -> None:
        super().__init__()
        self._frames = _input_frames(codec, 1024)
        self._period_s = period_s
        self._t0_s = time.monotonic() + phase_s
        self._cycle = 0
        self._queue: list[can.Message] = []

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._queue and time.monotonic() >= self._t0_s + self._cycle * self._period_s:
            self._queue = list(self._frames[self._cycle % 1024])
            self._cycle += 1
        if self._queue:
            return self._queue.pop(0), False
        return None, False


def measure_lateness(
    cycles_seconds: float, bare_seconds: float, progress: Callable[[str], None] | None = None
) -> dict[str, Any]:
    """The wall-clock gateway loop for ``cycles_seconds``, then a bare loop on a 10 ms grid
    for ``bare_seconds``: lateness p99 of each, and the gateway's cycle count."""
    from dbc.codec import Codec, GatewayMode
    from gateway.node import build_gateway
    from timing.ratekeeper import RateKeeper

    codec = Codec.default()
    clock = _RecordingClock()
    bare = _RecordingClock()
    bus = FeedBus(codec, GATEWAY_PERIOD_S, GATEWAY_PERIOD_S / 2)
    try:
        node = build_gateway(bus, codec, clock=clock, duration_s=cycles_seconds)
        if progress:
            progress(f"wall-clock gateway loop, {cycles_seconds:g} s")
        node.run_wall(threading.Event())
    finally:
        bus.shutdown()
    if progress:
        progress(f"bare sleep loop on the same 10 ms deadlines, {bare_seconds:g} s")
    keeper = RateKeeper(node.period_s, bare)
    end = keeper.t0_s + bare_seconds
    while time.monotonic() < end - 1e-9:
        keeper.wait()
    gateway_lateness = clock.lateness_s
    p99 = percentile(gateway_lateness, 99) * 1e6
    bare_p99 = percentile(bare.lateness_s, 99) * 1e6
    woken_late = clock.skips_woken_late(node.period_s)
    # the rest, a skip at the end of the first cycle (not begun on a wake-up) included
    overran = node.overruns - woken_late
    return {
        "lateness_us_p99": p99,
        "bare_loop_lateness_us_p99": bare_p99,
        "cycles": node.cycles,
        "overruns": node.overruns,
        "overruns_woken_late": woken_late,
        "overruns_work": overran,
        "lateness_us_max": max(gateway_lateness) * 1e6,
        "bare_loop_lateness_us_max": max(bare.lateness_s) * 1e6,
        "bare_loop_overruns": keeper.overruns,
        "active_cycles": node.mode_cycles[GatewayMode.ACTIVE],
    }


def measure_sync_speedup(
    transport: str, runs: int, scenario: str, duration_s: float | None
) -> float:
    """Simulated seconds per wall second of a lock-step run (the median of ``runs``)."""
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan
    from vehicle_sim.scenarios import get_scenario

    simulated_s = duration_s if duration_s is not None else get_scenario(scenario).duration_s
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(runs):
            cfg = RunConfig(
                NodePlan(scenario=scenario, duration_s=duration_s),
                transport,  # type: ignore[arg-type]  # "virtual" or "remote"
                log_path=Path(tmp) / f"{i}.log",
            )
            walls.append(run(cfg).wall_time_s)
    return simulated_s / statistics.median(walls)


def measure_lockstep_floor(periods: int, round_trips: int = 2000) -> dict[str, float]:
    """What a lock-step period costs at least, in this process: the two nodes' own work, and
    one hand-off between two threads.

    ``nodes_us_per_period``: a period of :func:`lockstep_without_bus`, every encode, decode,
    E2E and SecOC check, the law and the plant.
    ``sync_inprocess_ceiling``: the period over that, the speed-up a lock step could reach
    here if its bus cost nothing. ``thread_round_trip_us``: one ``queue.Queue`` ping-pong
    between two threads, what a lock step with a thread per node pays several times a period
    (the in-process lock step runs in one thread for that reason: :mod:`rda.inprocess`).
    """
    import queue

    from dbc.codec import GatewayMode

    loop_s, answers, gateway = lockstep_without_bus(periods)
    nodes_us = loop_s / periods * 1e6
    assert answers == periods, f"the gateway answered {answers} of {periods} periods"
    assert gateway.mode_cycles[GatewayMode.ACTIVE] > 0, "the floor must exercise the law"
    perf = time.perf_counter_ns
    ping: queue.Queue[int] = queue.Queue()
    pong: queue.Queue[int] = queue.Queue()

    def echo() -> None:
        for _ in range(round_trips):
            pong.put(ping.get())

    thread = threading.Thread(target=echo, name="bench-echo")
    thread.start()
    t0 = perf()
    for i in range(round_trips):
        ping.put(i)
        pong.get()
    round_trip_us = (perf() - t0) / round_trips / 1000.0
    thread.join()
    period_us = GATEWAY_PERIOD_S * 1e6
    return {
        "nodes_us_per_period": nodes_us,
        "thread_round_trip_us": round_trip_us,
        "sync_inprocess_ceiling": period_us / nodes_us,
    }


def lockstep_without_bus(
    periods: int, on_answer: Callable[[can.Message], None] | None = None
) -> tuple[float, int, Any]:
    """fig10's car and gateway in lock step in one thread, with no bus at all: the car's
    frames of period ``k`` that the gateway's receive filter passes, and its SimSync, go
    straight into :meth:`GatewayNode.on_sync_stream`, whose answers (each also given to
    ``on_answer``) go straight into the car's ``on_frame``. Returns the loop's seconds, the
    periods the gateway answered, and the gateway."""
    from dbc.codec import Codec
    from gateway.node import build_gateway, gateway_receive_ids
    from timing.clock import FakeClock
    from vehicle_sim.node import build_vehicle

    codec = Codec.default()
    bus = NullBus()
    try:
        gateway = build_gateway(bus, codec, clock=FakeClock(), clock_mode="sync")
        car = build_vehicle(bus, codec, clock=FakeClock(), clock_mode="sync")
        sim = car.sim
        pending: list[can.Message] = []
        answers = 0
        reads = frozenset(gateway_receive_ids(codec))  # what a bus would hand it
        t0 = time.perf_counter_ns()
        for _ in range(periods):
            k = sim.k
            command = None
            for msg in car.frames_for(sim.measure(), k):
                if msg.arbitration_id not in reads:
                    continue
                for answer in gateway.on_sync_stream(msg, pending) or ():
                    if on_answer is not None:
                        on_answer(answer)
                    answered, value = car.on_frame(answer, expect_cycle=k)
                    if answered:
                        command = value
                        answers += 1
            sim.advance(command)
        loop_s = (time.perf_counter_ns() - t0) / 1e9
    finally:
        bus.shutdown()
    return loop_s, answers, gateway


def measure_node_start(runs: int) -> float:
    """Median seconds from spawning ``rda gateway --clock sync`` on a hub to its hello."""
    return _node_start(runs, None)


def measure_node_start_forked(runs: int) -> dict[str, float | None]:
    """``node_start_forked_s`` and ``zygote_preload_s`` (module docstring); None without a
    zygote."""
    from rda.zygote import NODE_PRELOAD, Zygote

    t0 = time.monotonic()
    zygote = Zygote.start(NODE_PRELOAD)  # before the hub's threads
    if zygote is None:
        return {"node_start_forked_s": None, "zygote_preload_s": None}
    with zygote:
        zygote.wait_ready()
        preload_s = time.monotonic() - t0
        return {"node_start_forked_s": _node_start(runs, zygote), "zygote_preload_s": preload_s}


def _node_start(runs: int, zygote: Zygote | None) -> float:
    from busnode.bus import shutdown_bus
    from dbc.codec import Codec, GatewayStatus
    from rda.child import spawn, terminate
    from rda.remote_hub import RemoteHub

    status_id = Codec.default().frame_id(GatewayStatus)
    times = []
    with RemoteHub() as hub:
        bus = can.Bus(**hub.bus_kwargs, can_filters=[{"can_id": status_id, "can_mask": 0x7FF}])
        try:
            for _ in range(runs):
                t0 = time.monotonic()
                proc = spawn(
                    [sys.executable, "-m", "rda.cli", "gateway", "--clock", "sync",
                     "--interface", "remote", "--channel", hub.url], zygote,
                )  # fmt: skip
                try:
                    while True:
                        msg = bus.recv(timeout=60.0)
                        if msg is None:
                            raise RuntimeError("the gateway sent no hello within 60 s")
                        if msg.arbitration_id == status_id:
                            times.append(time.monotonic() - t0)
                            break
                finally:
                    terminate(proc, 5.0)
                    while bus.recv(timeout=0.05) is not None:
                        pass  # its last words
        finally:
            shutdown_bus(bus)
    return statistics.median(times)


def measure_law(steps: int, vehicles: int = 10_000) -> dict[str, float]:
    """The control law alone: one scalar step, and one batched step of ``vehicles`` (the same
    object, arrays), per vehicle."""
    import numpy as np

    from gateway.control_law import ControlLaw, LawConfig, Method
    from gateway.controller import load_bank

    bank = load_bank()
    law = ControlLaw(bank, LawConfig(method=Method.PROPOSED))
    perf = time.perf_counter_ns
    law.step(4.2, 0.001, 0.0, 25.0)
    t0 = perf()
    for _ in range(steps):
        law.step(4.2, 0.001, 0.0, 25.0)
    scalar_us = (perf() - t0) / steps / 1000.0
    batch = ControlLaw(bank, LawConfig(method=Method.PROPOSED), n=vehicles)
    y = np.linspace(-6.0, 6.0, vehicles)
    z = np.zeros(vehicles)
    u = np.linspace(15.0, 35.0, vehicles)
    batch.step(y, z, z, u)
    batch_steps = max(1, steps // 100)
    t0 = perf()
    for _ in range(batch_steps):
        batch.step(y, z, z, u)
    per_vehicle_ns = (perf() - t0) / batch_steps / vehicles
    return {"law_step_us": scalar_us, "law_batch_ns_per_vehicle": per_vehicle_ns}


def run_bench(config: BenchConfig, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Every figure of :data:`KEYS`, plus how they were measured."""

    def say(text: str) -> None:
        if progress:
            progress(text)

    out: dict[str, Any] = dict.fromkeys(KEYS)
    say(f"gateway cycle in process, {config.cycles} cycles")
    out.update(measure_cycle(config.cycles))
    out["cycle_over_codec_floor"] = out["cycle_us_p50"] / out["codec_floor_us_p50"]
    say("the cycle by piece, each alone")
    also: dict[str, Any] = dict(measure_cycle_pieces(config.cycles))
    say("the cycle's library calls alone")
    also.update(measure_library_floor(config.cycles))
    say("control law alone, scalar and 10 000 vehicles batched")
    also.update(measure_law(config.cycles))
    say("lock-step floor: both nodes' work with no bus, and one thread hand-off")
    also.update(measure_lockstep_floor(config.floor_periods))
    late = measure_lateness(config.cycles_seconds, config.bare_seconds, say)
    out["lateness_us_p99"] = late["lateness_us_p99"]
    out["bare_loop_lateness_us_p99"] = late["bare_loop_lateness_us_p99"]
    out["lateness_ratio_p99"] = late["lateness_us_p99"] / late["bare_loop_lateness_us_p99"]
    out["cycles_in_60_s"] = late["cycles"] if config.cycles_seconds == 60.0 else None
    for key, transport in (
        ("sync_speedup_inprocess", "virtual"),
        ("sync_speedup_two_process", "remote"),
    ):
        say(f"lock-step {config.sync_scenario} over {transport}, {config.sync_runs} runs")
        out[key] = measure_sync_speedup(
            transport, config.sync_runs, config.sync_scenario, config.sync_duration_s
        )
    say(f"gateway start-up on a hub, {config.start_runs} runs")
    out["node_start_s"] = measure_node_start(config.start_runs)
    say(f"gateway start-up forked from a zygote, {config.start_runs} runs")
    forked = measure_node_start_forked(config.start_runs)
    from rda.bench_campaign import measure_campaign, measure_speedup

    say(f"campaign of {config.campaign_vehicles} vehicles (fig10, proposed)")
    camp = measure_campaign(config.campaign_vehicles)
    say(
        f"the same closed loop with python-control (1 kHz; and the lighter 100 Hz loop), "
        f"{config.python_control_runs} runs each"
    )
    speed = measure_speedup(
        camp["campaign_wall_s"], camp["campaign_vehicles"], config.python_control_runs
    )
    out["campaign_vehicle_seconds_per_s"] = camp.pop("campaign_vehicle_seconds_per_s")
    out["campaign_speedup_vs_python_control"] = speed.pop("campaign_speedup_vs_python_control")
    also.update(camp)
    also.update(speed)
    also.update(forked)
    out["also"] = also
    out["notes"] = {}
    out["measured"] = {
        "cycles": config.cycles,
        "cycles_seconds": config.cycles_seconds,
        "cycles_run": late["cycles"],
        "cycles_expected": round(config.cycles_seconds / GATEWAY_PERIOD_S),
        "overruns": late["overruns"],
        #: the overruns after a wake-up later than the cycle's work (the machine's), and
        #: after work longer than that (the gateway's own)
        "overruns_woken_late": late["overruns_woken_late"],
        "overruns_work": late["overruns_work"],
        "lateness_us_max": late["lateness_us_max"],
        "bare_loop_lateness_us_max": late["bare_loop_lateness_us_max"],
        "bare_loop_overruns": late["bare_loop_overruns"],
        "active_cycles": late["active_cycles"],
        "bare_seconds": config.bare_seconds,
        "sync_scenario": config.sync_scenario,
        "sync_duration_s": config.sync_duration_s,
        "sync_runs": config.sync_runs,
        "start_runs": config.start_runs,
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "python": sys.version.split()[0],
        #: "compiled" (the mypyc build ran), or why the sources ran (rda_base.compiled)
        "compiled": rda_base.compiled.STATUS,
    }
    return out
