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
import sys
import tempfile
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import can

from rda.child import collect_lines, spawn, terminate
from rda.errors import StartupError, UsageError
from rda.remote_hub import RemoteHub
from rda.transport import Transport, TransportRequest, choose_transport, shutdown_bus


@dataclass(frozen=True)
class RunConfig:
    scenario: str = "fig10"
    method: str = "proposed"
    clock: Literal["sync", "wall"] = "sync"
    transport: TransportRequest = "auto"
    channel: str = "vcan0"
    duration_s: float | None = None
    params: tuple[str, ...] = ()  #: NAME=VALUE overrides of the true plant
    sensors: tuple[str, ...] = ()  #: NAME=VALUE overrides of the sensor chain
    plant: str = "linear"
    controller: Path | None = None
    log_path: Path = Path("out/run.log")
    sync_timeout_s: float = 1.0
    #: how long the simulator waits for the gateway it was started with to say hello; the
    #: orchestrator notices a gateway that dies first, so this only bounds a very slow start
    #: (under emulation a node's imports alone take up to a minute)
    gateway_wait_s: float = 300.0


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
def bus_logger(bus: can.BusABC, log_path: Path, listener: can.Listener) -> Iterator[can.Notifier]:
    """Write every frame on ``bus`` to ``log_path`` (python-can picks the format by suffix)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    writer = can.Logger(str(log_path))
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
    dt = 0.01

    started = time.monotonic()

    def report(sync_frames: int) -> None:
        if progress is not None:  # lock step: simulated time; wall clock: elapsed time
            progress(sync_frames * dt if config.clock == "sync" else time.monotonic() - started)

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
    from gateway.clock import MonotonicClock
    from gateway.control_law import ControlLaw, LawConfig, Method
    from gateway.controller import load_bank
    from gateway.node import GatewayNode, gateway_receive_ids
    from rda.commands.simulate import parse_params
    from rda.transport import open_bus
    from vehicle_sim.node import VehicleNode, vehicle_receive_ids
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.sensors import parse_sensor
    from vehicle_sim.simulator import VehicleSimulator

    scenario = get_scenario(config.scenario)
    params = parse_params(list(config.params))
    bank = load_bank(config.controller)
    channel = f"rda-run-{uuid.uuid4().hex[:8]}"
    kwargs = {"interface": "virtual", "channel": channel}
    buses: list[can.BusABC] = []
    try:
        log_bus = open_bus(kwargs)
        buses.append(log_bus)
        gw_bus = open_bus(kwargs, receive_ids=gateway_receive_ids(codec))
        buses.append(gw_bus)
        veh_bus = open_bus(kwargs, receive_ids=vehicle_receive_ids(codec))
        buses.append(veh_bus)
        clock = MonotonicClock()
        law = ControlLaw(bank, LawConfig(method=Method(config.method)))
        gateway = GatewayNode(gw_bus, codec, law, clock, clock_mode=config.clock)
        sim = VehicleSimulator(
            scenario, params, bank.dt_s, config.plant, sensors=parse_sensor(list(config.sensors))
        )
        vehicle = VehicleNode(
            veh_bus, codec, sim, clock, clock_mode=config.clock, duration_s=config.duration_s,
            sync_timeout_s=config.sync_timeout_s,
        )  # fmt: skip
        listener = ProgressListener(sync_id, report)
        stop_gw, stop_veh = threading.Event(), threading.Event()
        with bus_logger(log_bus, config.log_path, listener):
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


def _node_command(
    node: str, bus_args: Sequence[str], extra: Sequence[str], stats: Path
) -> list[str]:
    return [sys.executable, "-m", "rda.cli", node, *bus_args, *extra, "--stats-json", str(stats)]


def _run_processes(
    config: RunConfig, transport: Transport, sync_id: int, report: Callable[[int], None]
) -> tuple[dict[str, Any], dict[str, Any], int]:
    from rda.transport import open_bus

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
        stack.enter_context(bus_logger(log_bus, config.log_path, listener))

        gw_extra = ["--clock", config.clock, "--method", config.method]
        if config.controller:
            gw_extra += ["--controller", str(config.controller)]
        veh_extra = [
            "--scenario", config.scenario, "--clock", config.clock,
            "--plant", config.plant, "--sync-timeout", str(config.sync_timeout_s),
            "--gateway-wait", str(config.gateway_wait_s),
        ]  # fmt: skip
        if config.duration_s is not None:
            veh_extra += ["--duration", str(config.duration_s)]
        for p in config.params:
            veh_extra += ["--param", p]
        for s in config.sensors:
            veh_extra += ["--sensor", s]
        children: list[_Child] = []
        try:
            gateway = _spawn(
                "gateway", _node_command("gateway", bus_args, gw_extra, tmp / "g.json")
            )
            children.append(gateway)
            vehicle = _spawn(
                "vehicle", _node_command("vehicle", bus_args, veh_extra, tmp / "v.json")
            )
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
