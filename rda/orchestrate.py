"""``rda run``'s engine: the vehicle simulator and the gateway on one bus, everything logged.

Transports:

``socketcan``  the nodes are two processes on a kernel CAN channel (``vcan0``);
``remote``     two processes on a python-can-remote hub this module starts on 127.0.0.1;
``virtual``    both nodes in this process, as threads on python-can's in-process bus.

The orchestrator's own bus listens to everything and writes it with python-can's logger
(candump format for ``.log``). Nothing is left running when it returns or fails.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import tempfile
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from busnode.bus import Transport, TransportRequest, choose_transport, shutdown_bus
from rda.child import collect_lines, spawn, terminate
from rda.remote_hub import RemoteHub
from rda.wiring import NodePlan, build_nodes, node_argv
from rda_base.errors import StartupError, UsageError
from timing import GATEWAY_PERIOD_S


@dataclass(frozen=True)
class RunConfig:
    """One ``rda run``: the nodes' plan (:class:`rda.wiring.NodePlan`), the transport and the
    log."""

    plan: NodePlan = field(default_factory=NodePlan)
    transport: TransportRequest = "auto"
    channel: str = "vcan0"
    log_path: Path = Path("out/run.log")


@dataclass
class RunResult:
    transport: Transport
    log_path: Path
    wall_time_s: float
    gateway_stats: dict[str, Any]
    vehicle_stats: dict[str, Any]
    frames_logged: int


class ProgressListener(can.Listener):
    """Counts frames, and reports simulated time from the SimSync frames (or wall time)."""

    def __init__(self, sync_id: int, report: Callable[[int], None] | None) -> None:
        self.sync_id = sync_id
        self.report = report
        self.frames = 0
        self.sync_frames = 0
        self._last_report = time.monotonic()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.arbitration_id == self.sync_id:
            self.sync_frames += 1
        now = time.monotonic()
        if self.report is not None and now - self._last_report >= 1.0:
            self._last_report = now
            self.report(self.sync_frames)


@contextlib.contextmanager
def bus_logger(
    bus: can.BusABC, log_path: Path, listener: can.Listener, channel: str
) -> Iterator[can.Notifier]:
    """Write every frame on ``bus`` to ``log_path`` (python-can picks the format by suffix),
    naming ``channel`` in formats that record one (candump's ``vcan0``, ``hub0``, ...)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    kwargs = {"channel": channel} if log_path.suffix == ".log" else {}
    writer = can.Logger(str(log_path), **kwargs)
    notifier = can.Notifier(bus, [writer, listener], timeout=0.05)
    try:
        yield notifier
    finally:
        notifier.stop()
        writer.stop()


def _quiesce(listener: ProgressListener, quiet_s: float = 0.3, limit_s: float = 3.0) -> None:
    """Wait until no frame has arrived for ``quiet_s`` (the last frames reach the logger)."""
    deadline = time.monotonic() + limit_s
    last = -1
    while time.monotonic() < deadline:
        if listener.frames == last:
            return
        last = listener.frames
        time.sleep(quiet_s)


def run(config: RunConfig, progress: Callable[[float], None] | None = None) -> RunResult:
    """Run one scenario on the bus. ``progress`` gets the simulated time now and then."""
    from dbc.codec import Codec, SimSync

    transport = choose_transport(config.transport, config.channel)
    codec = Codec.default()
    sync_id = codec.frame_id(SimSync)
    dt = GATEWAY_PERIOD_S

    started = time.monotonic()

    def report(sync_frames: int) -> None:
        if progress is not None:  # lock step: simulated time; wall clock: elapsed time
            lock_step = config.plan.clock == "sync"
            progress(sync_frames * dt if lock_step else time.monotonic() - started)

    wall0 = time.perf_counter()
    if transport == "virtual":
        g, v, frames = _run_in_process(config, codec, sync_id, report)
    else:
        g, v, frames = _run_processes(config, transport, sync_id, report)
    return RunResult(transport, config.log_path, time.perf_counter() - wall0, g, v, frames)


# --------------------------------------------------------------------------- in process
def _run_in_process(
    config: RunConfig, codec: Any, sync_id: int, report: Callable[[int], None]
) -> tuple[dict[str, Any], dict[str, Any], int]:
    from busnode.bus import open_bus

    channel = f"rda-run-{uuid.uuid4().hex[:8]}"
    kwargs = {"interface": "virtual", "channel": channel}
    buses: list[can.BusABC] = []

    def bus_for(ids: Sequence[int] | None) -> can.BusABC:
        bus = open_bus(kwargs, receive_ids=ids)
        buses.append(bus)
        return bus

    try:
        log_bus = bus_for(None)
        gateway, vehicle = build_nodes(config.plan, bus_for, codec)
        listener = ProgressListener(sync_id, report)
        stop_gw, stop_veh = threading.Event(), threading.Event()
        with bus_logger(log_bus, config.log_path, listener, "virtual0"):
            gw_thread = threading.Thread(target=gateway.run, args=(stop_gw,), name="gateway")
            gw_thread.start()
            try:
                vehicle.run(stop_veh)
            finally:
                stop_gw.set()
                gw_thread.join(timeout=10.0)
            _quiesce(listener)
        return gateway.stats(), vehicle.stats(), listener.frames
    finally:
        for bus in buses:
            shutdown_bus(bus)


# ------------------------------------------------------------------------ two processes
@dataclass
class _Child:
    name: str
    proc: subprocess.Popen[bytes]
    output: deque[str] = field(default_factory=lambda: deque(maxlen=50))

    def tail(self) -> str:
        lines = [ln for ln in self.output if ln.strip()]
        return lines[-1] if lines else "(no output)"


def _spawn(name: str, argv: Sequence[str]) -> _Child:
    proc = spawn(argv)
    child = _Child(name, proc)
    assert proc.stdout is not None
    threading.Thread(
        target=collect_lines, args=(proc.stdout, child.output), daemon=True, name=f"{name}-out"
    ).start()
    return child


def _run_processes(
    config: RunConfig, transport: Transport, sync_id: int, report: Callable[[int], None]
) -> tuple[dict[str, Any], dict[str, Any], int]:
    from busnode.bus import open_bus

    with contextlib.ExitStack() as stack:
        if transport == "remote":
            hub = stack.enter_context(RemoteHub())
            bus_kwargs: dict[str, Any] = dict(hub.bus_kwargs)
        else:
            bus_kwargs = {"interface": "socketcan", "channel": config.channel}
        bus_args = ["--interface", bus_kwargs["interface"], "--channel", str(bus_kwargs["channel"])]
        log_bus = open_bus(bus_kwargs)
        stack.callback(shutdown_bus, log_bus)
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rda-run-")))
        listener = ProgressListener(sync_id, report)
        log_channel = config.channel if transport == "socketcan" else "hub0"
        stack.enter_context(bus_logger(log_bus, config.log_path, listener, log_channel))

        children: list[_Child] = []
        try:
            gateway = _spawn("gateway", node_argv("gateway", config.plan, bus_args, tmp / "g.json"))
            children.append(gateway)
            vehicle = _spawn("vehicle", node_argv("vehicle", config.plan, bus_args, tmp / "v.json"))
            children.append(vehicle)
            while vehicle.proc.poll() is None:
                if gateway.proc.poll() is not None:
                    _fail(gateway)
                time.sleep(0.05)
            if vehicle.proc.returncode != 0:
                _fail(vehicle)
            terminate(gateway.proc, 10.0)  # SIGTERM: a last zero correction and status OFF
            if gateway.proc.returncode != 0:
                _fail(gateway)
            _quiesce(listener)
        finally:
            for child in children:
                terminate(child.proc, 5.0)
        g = json.loads((tmp / "g.json").read_text())
        v = json.loads((tmp / "v.json").read_text())
        return g, v, listener.frames


def _fail(child: _Child) -> None:
    time.sleep(0.1)  # let the reader thread collect the last words
    status = child.proc.returncode
    if status == 2:
        raise UsageError(f"{child.name}: {child.tail()}")
    raise StartupError(f"{child.name} exited with status {status}: {child.tail()}")
