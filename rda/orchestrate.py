"""``rda run``'s engine: the vehicle simulator and the gateway on one bus, everything logged.

Transports:

``socketcan``  the nodes are two processes on a kernel CAN channel (``vcan0``);
``remote``     two processes on a python-can-remote hub this module starts on 127.0.0.1;
``virtual``    both nodes in this process, on python-can's in-process bus: in lock step in
               one thread (:mod:`rda.inprocess`), in real time or with a restart or an
               attacker as threads.

The two node processes, a restarted gateway and the remote hub are forked from a
:class:`rda.zygote.Zygote` started before anything else, so they do not pay for a fresh
interpreter and its imports; ``RDA_ZYGOTE=0`` (or a thread already running) starts fresh
interpreters instead.

The orchestrator's own bus listens to everything and writes it with python-can's logger
(candump format for ``.log``). Nothing is left running when it returns or fails.
"""

from __future__ import annotations

import contextlib
import json
import signal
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
from rda.attacker import Attacker
from rda.child import ChildProcess, collect_lines, signal_group, spawn, terminate, wait_any
from rda.faults import FaultPlan
from rda.hub_logger import ProgressListener, log_writer
from rda.lifecycle import InProcessLifecycle, ProcessLifecycle
from rda.remote_hub import RemoteHub
from rda.wiring import NodePlan, build_nodes, build_plan_gateway, node_argv
from rda.zygote import NODE_PRELOAD, Zygote
from rda_base.errors import OutputError, StartupError, UsageError
from timing import GATEWAY_PERIOD_S


@dataclass(frozen=True)
class RunConfig:
    """One ``rda run``: the nodes' plan (:class:`rda.wiring.NodePlan`), the transport and the
    log."""

    plan: NodePlan = field(default_factory=NodePlan)
    transport: TransportRequest = "auto"
    channel: str = "vcan0"
    log_path: Path = Path("out/run.log")
    #: faults to inject (``--inject``); the car's must also be in ``plan.inject``
    faults: FaultPlan = field(default_factory=FaultPlan)


@dataclass
class RunResult:
    transport: Transport
    log_path: Path
    wall_time_s: float
    gateway_stats: dict[str, Any]
    vehicle_stats: dict[str, Any]
    frames_logged: int
    #: frames the attacker sent per fault spec (spoof, replay, flood), and per ID
    attacker_sent: dict[str, int] = field(default_factory=dict)
    attacker_sent_ids: dict[int, int] = field(default_factory=dict)


@contextlib.contextmanager
def bus_logger(
    bus: can.BusABC, log_path: Path, listener: can.Listener, channel: str
) -> Iterator[can.Notifier]:
    """Write every frame on ``bus`` to ``log_path`` (python-can picks the format by suffix),
    naming ``channel`` in formats that record one (candump's ``vcan0``, ``virtual0``, ...)."""
    with log_writer(log_path, channel) as writer:
        # recv's timeout bounds how long stop() waits for the notifier's thread
        notifier = can.Notifier(bus, [writer, listener], timeout=0.01)
        try:
            yield notifier
        finally:
            notifier.stop()


def _await_logged(
    listener: ProgressListener, expected: int | None, limit_s: float = 3.0
) -> None:
    """Return once the logger has every frame of the run.

    ``expected`` is what the participants say they sent (their ``sent`` counters): the wait
    ends the moment the logger has that many, with no idle time. When it is not known (a
    SIGKILLed gateway cannot report), or the count is not reached within ``limit_s``, the bus
    must be quiet for a while instead (:func:`_quiesce`).
    """
    if expected is not None:
        deadline = time.monotonic() + limit_s
        while listener.frames < expected and time.monotonic() < deadline:
            time.sleep(0.001)
        if listener.frames >= expected:
            return
    _quiesce(listener)


def _sent(*counters: dict[str, int] | None) -> int | None:
    """Frames sent in all, from each participant's per-name counts (None if one is unknown)."""
    if any(c is None for c in counters):
        return None
    return sum(sum(c.values()) for c in counters if c is not None)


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
    attacker = Attacker(config.faults.attacker, codec, dt) if config.faults.attacker else None
    if transport == "virtual":
        g, v, frames = _run_in_process(config, codec, sync_id, report, attacker)
    else:
        g, v, frames = _run_processes(config, transport, sync_id, report, attacker)
    wall_s = time.perf_counter() - wall0
    sent = dict(attacker.sent) if attacker else {}
    sent_ids = dict(attacker.sent_ids) if attacker else {}
    return RunResult(transport, config.log_path, wall_s, g, v, frames, sent, sent_ids)


@contextlib.contextmanager
def _attacking(attacker: Attacker | None, bus: Callable[[], can.BusABC]) -> Iterator[None]:
    """The attacker as a third participant, on a bus of its own, for the run's duration."""
    if attacker is None:
        yield
        return
    stop = threading.Event()
    thread = threading.Thread(target=attacker.run, args=(bus(), stop), name="attacker")
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=10.0)


def _merged_gateway_stats(instances: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """One gateway's stats for a run with restarts: the last one's, frames sent summed over
    every instance that could report (a SIGKILLed process cannot; a gateway killed for good
    leaves none, and then there are no stats but an empty ``sent``)."""
    merged = dict(instances[-1]) if instances else {}
    sent: dict[str, int] = {}
    for stats in instances:
        for name, n in stats.get("sent", {}).items():
            sent[name] = sent.get(name, 0) + n
    merged["sent"] = sent
    merged["instances"] = list(instances)
    return merged


# --------------------------------------------------------------------------- in process
def _run_in_process(
    config: RunConfig,
    codec: Any,
    sync_id: int,
    report: Callable[[int], None],
    attacker: Attacker | None = None,
) -> tuple[dict[str, Any], dict[str, Any], int]:
    from busnode.bus import open_bus
    from gateway.node import gateway_receive_ids

    channel = f"rda-run-{uuid.uuid4().hex[:8]}"
    kwargs = {"interface": "virtual", "channel": channel}
    buses: list[can.BusABC] = []
    faults = config.faults
    lifecycle = (
        InProcessLifecycle(faults.kill_s, faults.restart_s, codec, GATEWAY_PERIOD_S)
        if faults.kill_s is not None
        else None
    )
    gateway_ids = gateway_receive_ids(codec)

    def raw_bus(ids: Sequence[int] | None) -> can.BusABC:
        bus = open_bus(kwargs, receive_ids=ids)
        buses.append(bus)
        return bus

    def bus_for(ids: Sequence[int] | None) -> can.BusABC:
        bus = raw_bus(ids)
        if lifecycle is None:
            return bus
        is_gateway = ids is not None and list(ids) == gateway_ids
        proxy = lifecycle.gateway_bus(bus) if is_gateway else lifecycle.vehicle_bus(bus)
        buses.append(proxy)
        return proxy

    try:
        if lifecycle is None and attacker is None and config.plan.clock == "sync":
            return _run_in_one_thread(config, codec, sync_id, report, raw_bus)
        log_bus = raw_bus(None)
        gateway, vehicle = build_nodes(config.plan, bus_for, codec)
        restart_bus = lifecycle.restart_bus(raw_bus(gateway_ids)) if lifecycle else None
        if restart_bus is not None:
            buses.append(restart_bus)
        listener = ProgressListener(sync_id, report)
        stop_gw, stop_veh = threading.Event(), threading.Event()
        with (
            bus_logger(log_bus, config.log_path, listener, "virtual0"),
            _attacking(attacker, lambda: raw_bus(None)),
        ):
            if lifecycle is None:
                gw_thread = threading.Thread(target=gateway.run, args=(stop_gw,), name="gateway")
                gw_thread.start()
            else:
                lifecycle.start(
                    gateway, stop_gw, lambda bus: build_plan_gateway(config.plan, bus, codec)
                )
            try:
                vehicle.run(stop_veh)
            finally:
                stop_gw.set()
                if lifecycle is None:
                    gw_thread.join(timeout=10.0)
                else:
                    lifecycle.join(10.0)
            # a lifecycle's proxies drop frames the gateway counts as sent: no exact count
            expected = (
                _sent(gateway.sent, vehicle.sent, attacker.sent if attacker else {})
                if lifecycle is None and not gw_thread.is_alive()
                else None
            )
            _await_logged(listener, expected)
        instances = lifecycle.gateways if lifecycle else [gateway]
        g = _merged_gateway_stats([n.stats() for n in instances])
        return g, vehicle.stats(), listener.frames
    finally:
        for bus in buses:
            shutdown_bus(bus)


def _run_in_one_thread(
    config: RunConfig,
    codec: Any,
    sync_id: int,
    report: Callable[[int], None],
    raw_bus: Callable[[Sequence[int] | None], can.BusABC],
) -> tuple[dict[str, Any], dict[str, Any], int]:
    """The plain lock step in process: the gateway runs whenever the car waits, and the log
    is written as frames are sent (:mod:`rda.inprocess`), no thread hand-offs."""
    from gateway.node import gateway_receive_ids
    from rda.inprocess import OneThreadLockStep

    gateway_ids = gateway_receive_ids(codec)
    listener = ProgressListener(sync_id, report)
    with log_writer(config.log_path, "virtual0") as writer:
        stepper = OneThreadLockStep(gateway_ids, [writer, listener])

        wrappers: list[can.BusABC] = []

        def bus_for(ids: Sequence[int] | None) -> can.BusABC:
            if ids is not None and list(ids) == gateway_ids:
                bus: can.BusABC = stepper.gateway_bus(raw_bus(None))  # the stepper filters
            else:
                bus = stepper.car_bus(raw_bus(ids))
            wrappers.append(bus)
            return bus

        try:
            gateway, vehicle = build_nodes(config.plan, bus_for, codec)
            stepper.attach(gateway)
            try:
                vehicle.run(threading.Event())
            finally:  # also on Ctrl-C: the gateway's last words, and the log complete
                stepper.finish()
        finally:
            for bus in wrappers:
                bus.shutdown()
        sent = _sent(gateway.sent, vehicle.sent)
        if sent != listener.frames:  # each frame is logged as it is sent: never
            raise RuntimeError(f"the log holds {listener.frames} frames of the {sent} sent")
    return _merged_gateway_stats([gateway.stats()]), vehicle.stats(), listener.frames


# ------------------------------------------------------------------------ two processes
@dataclass
class _Child:
    name: str
    proc: ChildProcess
    output: deque[str] = field(default_factory=lambda: deque(maxlen=50))

    def tail(self) -> str:
        lines = [ln for ln in self.output if ln.strip()]
        return lines[-1] if lines else "(no output)"


def _spawn(name: str, argv: Sequence[str], zygote: Zygote | None) -> _Child:
    proc = spawn(argv, zygote)
    child = _Child(name, proc)
    assert proc.stdout is not None
    threading.Thread(
        target=collect_lines, args=(proc.stdout, child.output), daemon=True, name=f"{name}-out"
    ).start()
    return child


def _run_processes(
    config: RunConfig,
    transport: Transport,
    sync_id: int,
    report: Callable[[int], None],
    attacker: Attacker | None = None,
) -> tuple[dict[str, Any], dict[str, Any], int]:
    from busnode.bus import open_bus
    from dbc.codec import Codec

    with contextlib.ExitStack() as stack:
        zygote = Zygote.start(NODE_PRELOAD)  # first: the hub and the logger start threads
        if zygote is not None:
            stack.callback(zygote.close)  # last: after every child has been stopped
        listener = ProgressListener(sync_id, report)
        hub: RemoteHub | None = None
        if transport == "remote":
            # The hub writes the log itself: a logging client would cost the hub a relay of
            # every frame (fig10: 8.7x real time with one, 10x this way; rda/hub_logger.py).
            hub = stack.enter_context(
                RemoteHub(zygote=zygote, log_path=config.log_path, count_id=sync_id)
            )
            bus_kwargs: dict[str, Any] = dict(hub.bus_kwargs)
        else:
            bus_kwargs = {"interface": "socketcan", "channel": config.channel}
        bus_args = ["--interface", bus_kwargs["interface"], "--channel", str(bus_kwargs["channel"])]
        tmp = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="rda-run-")))
        # The run's own clients, closed before the hub is stopped (it waits for them).
        clients = stack.enter_context(contextlib.ExitStack())
        notifier: can.Notifier | None = None
        if hub is None:
            log_bus = _own_bus(clients, bus_kwargs)
            notifier = clients.enter_context(
                bus_logger(log_bus, config.log_path, listener, config.channel)
            )
        clients.enter_context(_attacking(attacker, lambda: _own_bus(clients, bus_kwargs)))

        children: list[_Child] = []
        gateways: list[_Child] = []  # the gateway processes, the running one last
        killed: set[int] = set()  # pids SIGKILLed on purpose (gateway-kill)

        def kill() -> None:
            killed.add(gateways[-1].proc.pid)
            signal_group(gateways[-1].proc, signal.SIGKILL)

        def restart() -> None:
            argv = node_argv("gateway", config.plan, bus_args, tmp / f"g{len(gateways)}.json")
            child = _spawn("gateway", argv, zygote)
            children.append(child)
            gateways.append(child)

        faults = config.faults
        if faults.kill_s is not None:
            codec = Codec.default()
            lifecycle = ProcessLifecycle(
                faults.kill_s, faults.restart_s, codec, GATEWAY_PERIOD_S, kill, restart
            )
            if notifier is None:  # the hub logs: the lifecycle needs only the SimSyncs
                sync_bus = open_bus(bus_kwargs, receive_ids=[sync_id])
                clients.callback(shutdown_bus, sync_bus)
                notifier = can.Notifier(sync_bus, [lifecycle], timeout=0.01)
                clients.callback(notifier.stop)
            else:
                notifier.add_listener(lifecycle)
        try:
            # The car first: it is listening by the time the gateway's first hello goes out,
            # rather than waiting for the next one (a tenth of a second later).
            v_argv = node_argv("vehicle", config.plan, bus_args, tmp / "v.json")
            vehicle = _spawn("vehicle", v_argv, zygote)
            children.append(vehicle)
            argv = node_argv("gateway", config.plan, bus_args, tmp / "g0.json")
            gateway = _spawn("gateway", argv, zygote)
            children.append(gateway)
            gateways.append(gateway)
            while vehicle.proc.poll() is None:
                current = gateways[-1]
                if current.proc.poll() is not None and current.proc.pid not in killed:
                    _fail(current)
                # woken the moment one exits; a restart changes gateways[-1] meanwhile
                alive = current.proc.pid not in killed
                wait_any([vehicle.proc, current.proc] if alive else [vehicle.proc], 0.05)
                if hub is not None:
                    listener.report_count(hub.logged_counted)
            if vehicle.proc.returncode != 0:
                _fail(vehicle)
            current = gateways[-1]
            if current.proc.pid not in killed:
                terminate(current.proc, 10.0)  # SIGTERM: a last zero correction and status OFF
                if current.proc.returncode != 0:
                    _fail(current)
            if hub is None:
                _await_logged(listener, _reported_sent(tmp, len(gateways), killed, attacker))
        finally:
            for child in children:
                terminate(child.proc, 5.0)
        clients.close()
        frames = listener.frames
        if hub is not None:
            hub.stop()  # the log is complete once every client has gone: then it is closed
            if hub.log_error is not None:
                raise OutputError(f"remote hub: {hub.log_error}")
            if not hub.log_closed:
                raise StartupError(f"remote hub: the log was not closed: {hub.output_tail()}")
            frames = hub.logged_frames
        reports = [tmp / f"g{i}.json" for i in range(len(gateways))]
        g = _merged_gateway_stats([json.loads(p.read_text()) for p in reports if p.exists()])
        v = json.loads((tmp / "v.json").read_text())
        return g, v, frames


def _reported_sent(
    tmp: Path, gateways: int, killed: set[int], attacker: Attacker | None
) -> int | None:
    """Frames the children's stats files say they sent, plus the attacker's; None when a
    gateway was killed (no stats) or a file is missing."""
    if killed:
        return None
    paths = [tmp / f"g{i}.json" for i in range(gateways)] + [tmp / "v.json"]
    try:
        counts = [json.loads(p.read_text()).get("sent", {}) for p in paths]
    except (OSError, ValueError):
        return None
    return _sent(*counts, attacker.sent if attacker else {})


def _own_bus(stack: contextlib.ExitStack, bus_kwargs: dict[str, Any]) -> can.BusABC:
    from busnode.bus import open_bus

    bus = open_bus(bus_kwargs)
    stack.callback(shutdown_bus, bus)
    return bus


def _fail(child: _Child) -> None:
    time.sleep(0.1)  # let the reader thread collect the last words
    status = child.proc.returncode
    if status == 2:
        raise UsageError(f"{child.name}: {child.tail()}")
    raise StartupError(f"{child.name} exited with status {status}: {child.tail()}")
