"""busnode.bus: opening buses python-can's way, SocketCAN detection, and the remote hub.

No test here depends on how fast the machine is: timeouts only bound how long a broken test
hangs, and frame order is made deterministic by the protocol of each test, not by sleeping.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import can
import pytest

from busnode import bus as transport
from busnode.bus import (
    add_bus_arguments,
    choose_transport,
    open_bus,
    receive_filters,
    shutdown_bus,
    vcan_available,
)
from rda import remote_hub
from rda.remote_hub import RemoteHub
from rda_base.errors import StartupError, UsageError

REPO = Path(__file__).resolve().parents[1]
RECV_TIMEOUT_S = 10.0  # only bounds a hang when a frame is lost; never a pass/fail threshold


@pytest.fixture
def no_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """Hide python-can's configuration: no environment variables, no config files."""
    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf configures python-can on this machine")
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))


def unique_channel() -> str:
    return f"test-{uuid.uuid4().hex[:10]}"


def frame(can_id: int, data: bytes = b"", extended: bool = False) -> can.Message:
    return can.Message(arbitration_id=can_id, data=data, is_extended_id=extended)


END = b"end"


def until_end(bus: can.BusABC) -> list[tuple[int, bool]]:
    """The (ID, extended) of every frame received before one whose data is ``END``."""
    got = []
    while (msg := recv(bus)).data != END:
        got.append((msg.arbitration_id, msg.is_extended_id))
    return got


def recv(bus: can.BusABC) -> can.Message:
    msg = bus.recv(timeout=RECV_TIMEOUT_S)
    assert msg is not None, "no frame arrived"
    return msg


def usage_error(config: argparse.Namespace | Mapping[str, Any]) -> str:
    with pytest.raises(UsageError) as info:
        bus = open_bus(config)
        shutdown_bus(bus)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("cannot open CAN bus: ")
    return message


def child_python(code: str, *args: str) -> subprocess.Popen[str]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), *sys.path])}
    return subprocess.Popen(
        [sys.executable, "-X", "dev", "-c", code, *args],
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env=env, cwd=REPO,
    )  # fmt: skip


def assert_gone(pid: int | None) -> None:
    assert pid is not None
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


# --- filters and open_bus ----------------------------------------------------------------------


def test_receive_filters_are_exact_matches() -> None:
    assert receive_filters([0x7FF, 0x100, 0x100, 0x800]) == [
        {"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x7FF, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x800, "can_mask": 0x1FFFFFFF, "extended": True},
    ]


@pytest.mark.parametrize("ids", [[], [-1], [0x20000000], ["0x100"], [True], "abc"])
def test_receive_filters_reject_bad_ids(ids: Any) -> None:
    with pytest.raises(UsageError, match="expected"):
        receive_filters(ids)


def test_open_bus_on_virtual_delivers_only_the_filtered_ids() -> None:
    config = {"interface": "virtual", "channel": unique_channel()}
    rx = open_bus(config, receive_ids=[0x100, 0x18FF0001])
    tx = open_bus(config)
    try:
        for msg in (
            frame(0x100),
            frame(0x101),
            frame(0x18FF0001, extended=True),
            frame(0x100, extended=True),  # same number, other format: not ours
            frame(0x18FF0002, extended=True),
            frame(0x100, b"\x02"),
            frame(0x100, END),
        ):
            tx.send(msg)
        assert until_end(rx) == [(0x100, False), (0x18FF0001, True), (0x100, False)]
        assert tx.recv(timeout=0.0) is None  # no echo of one's own frames (delivery is synchronous)
    finally:
        shutdown_bus(rx)
        shutdown_bus(tx)


def test_add_bus_arguments_are_python_cans_and_leave_omitted_options_unset() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    args = parser.parse_args(["-i", "virtual", "--channel", "x", "--bitrate", "500000"])
    assert (args.interface, args.channel, args.bitrate) == ("virtual", "x", 500000)
    assert vars(parser.parse_args([])) == {}  # so python-can's configuration can fill them in


def test_open_bus_from_parsed_arguments() -> None:
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    channel = unique_channel()
    bus = open_bus(parser.parse_args(["-i", "virtual", "-c", channel]), receive_ids=[0x10])
    try:
        assert channel in bus.channel_info
        assert bus.filters == receive_filters([0x10])
    finally:
        shutdown_bus(bus)


def test_open_bus_falls_back_to_python_cans_environment(
    no_can_config: None, monkeypatch: pytest.MonkeyPatch
) -> None:
    channel = unique_channel()
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", channel)
    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    bus = open_bus(parser.parse_args([]))
    try:
        assert channel in bus.channel_info
    finally:
        shutdown_bus(bus)


def test_open_bus_reads_python_cans_config_file(no_can_config: None, tmp_path: Path) -> None:
    channel = unique_channel()
    (tmp_path / ".canrc").write_text(f"[default]\ninterface = virtual\nchannel = {channel}\n")
    bus = open_bus({})
    try:
        assert channel in bus.channel_info
    finally:
        shutdown_bus(bus)


def test_unknown_interface_is_a_one_line_usage_error(monkeypatch: pytest.MonkeyPatch) -> None:
    expected = "interface 'foo' is unknown; expected one of: socketcan, virtual, remote, "
    assert expected in usage_error({"interface": "foo", "channel": "x"})
    monkeypatch.setenv("CAN_INTERFACE", "foo")
    assert expected in usage_error(argparse.Namespace())


def test_no_configuration_at_all(no_can_config: None) -> None:
    message = usage_error(argparse.Namespace())
    assert "no interface given" in message
    assert "CAN_INTERFACE" in message


def test_missing_channel(no_can_config: None) -> None:
    assert "interface 'remote' needs a channel" in usage_error({"interface": "remote"})


def test_nothing_listening_at_the_remote_address() -> None:
    with socket.socket() as sock:  # a port that was free a moment ago and has no listener
        sock.bind((transport.LOOPBACK, 0))
        port = sock.getsockname()[1]
    message = usage_error({"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"})
    assert "nothing is listening" in message


# --- SocketCAN -----------------------------------------------------------------------------------


def test_socketcan_that_cannot_work_here_is_a_usage_error() -> None:
    if vcan_available("vcan0"):
        pytest.skip("vcan0 works on this machine")
    message = usage_error({"interface": "socketcan", "channel": "vcan0"})
    assert "socketcan" in message


def test_vcan_available_is_false_cleanly_without_kernel_can() -> None:
    if transport._af_can_problem() is None:
        pytest.skip("this kernel has CAN")
    assert vcan_available() is False
    assert vcan_available("no-such-can9") is False


def test_socketcan_problems_name_the_missing_or_down_channel(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setattr(transport, "_af_can_problem", lambda: None)
    for name, kind, flags in (("vcan0", 280, 0x0), ("eth0", 1, 0x1003)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "type").write_text(f"{kind}\n")
        (tmp_path / name / "flags").write_text(f"{flags:#x}\n")

    def problem(channel: str | None) -> str | None:
        return transport._socketcan_problem(channel, sys_class_net=tmp_path)

    assert "'vcan1' is not present (create it: ip link add dev vcan1 type vcan" in str(
        problem("vcan1")
    )
    assert "'vcan0' is down" in str(problem("vcan0"))
    assert "'eth0' is not a CAN interface" in str(problem("eth0"))
    assert "needs a channel" in str(problem(None))
    assert "not a network interface name" in str(problem("../etc"))


def test_choose_transport() -> None:
    assert choose_transport("auto") == ("socketcan" if vcan_available("vcan0") else "remote")
    assert choose_transport("remote") == "remote"
    assert choose_transport("virtual") == "virtual"
    with pytest.raises(UsageError, match=r"expected a transport in \[auto, socketcan"):
        choose_transport("carrier-pigeon")  # type: ignore[arg-type]
    if not vcan_available("vcan0"):
        with pytest.raises(UsageError, match="transport 'socketcan' cannot be used"):
            choose_transport("socketcan")


# --- the remote hub ------------------------------------------------------------------------------

SENDER = """
import sys, can
from busnode.bus import open_bus
n = int(sys.argv[2])
bus = open_bus({"interface": "remote", "channel": sys.argv[1]})
try:
    for i in range(n):
        bus.send(can.Message(arbitration_id=0x123, data=i.to_bytes(4, "big"), is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x456, data=b"x", is_extended_id=False))
finally:
    bus.shutdown()  # python-can-remote's own shutdown, to check that it is clean
"""

PONGER = """
import sys, can
from busnode.bus import open_bus, shutdown_bus
bus = open_bus({"interface": "remote", "channel": sys.argv[1]}, receive_ids=[0x100])
try:
    print("ready", flush=True)
    while (msg := bus.recv(30.0)) is not None and msg.data != b"stop":
        bus.send(can.Message(arbitration_id=0x101, data=msg.data, is_extended_id=False))
finally:
    shutdown_bus(bus)
"""


@pytest.fixture(scope="module")
def hub() -> Iterator[RemoteHub]:
    with RemoteHub() as running:
        yield running


def test_hub_bus_kwargs(hub: RemoteHub) -> None:
    assert hub.bus_kwargs == {"interface": "remote", "channel": f"ws://127.0.0.1:{hub.port}/"}


def test_two_processes_exchange_frames_in_order_through_the_hub(hub: RemoteHub) -> None:
    n = 500
    rx = open_bus(hub.bus_kwargs, receive_ids=[0x123])
    try:
        child = child_python(SENDER, hub.url, str(n))  # rx is connected before the child sends
        try:
            got = [int.from_bytes(recv(rx).data, "big") for _ in range(n)]
            _, stderr = child.communicate(timeout=60)
        finally:
            child.kill()
            child.wait()
        assert got == list(range(n))
        assert child.returncode == 0, stderr
        assert "not properly shut down" not in stderr  # its shutdown was clean
        assert "ResourceWarning" not in stderr
    finally:
        shutdown_bus(rx)


def test_hub_filters_in_the_hub_and_does_not_echo_by_default(hub: RemoteHub) -> None:
    a = open_bus(hub.bus_kwargs)
    b = open_bus(hub.bus_kwargs, receive_ids=[0x10, 0x20])
    try:
        a.send(frame(0x11, b"no"))  # filtered out for b
        a.send(frame(0x10, b"x"))
        first = recv(b)
        assert (first.arbitration_id, bytes(first.data)) == (0x10, b"x")
        b.send(frame(0x20, b"y"))
        # Had the hub echoed a's frames back, they would be queued for a before b's reply.
        assert bytes(recv(a).data) == b"y"
        a.send(frame(0x12, b"no"))
        a.send(frame(0x20, b"z"))
        assert bytes(recv(b).data) == b"z"  # 0x12 never reached b
    finally:
        shutdown_bus(a)
        shutdown_bus(b)


def test_hub_echoes_own_frames_when_asked(hub: RemoteHub) -> None:
    c = open_bus({**hub.bus_kwargs, "receive_own_messages": True})
    try:
        c.send(frame(0x33, b"me"))
        echo = recv(c)
        assert (echo.arbitration_id, bytes(echo.data)) == (0x33, b"me")
    finally:
        shutdown_bus(c)


def test_hub_process_is_gone_after_the_context_exits() -> None:
    with RemoteHub() as hub:
        assert hub.running
        os.kill(hub.pid or 0, 0)  # alive
    assert not hub.running
    assert_gone(hub.pid)


def test_bogus_interface_is_a_startup_error_and_leaves_no_process() -> None:
    hub = RemoteHub(interface="bogus")
    with pytest.raises(StartupError, match="invalid choice: 'bogus'"):
        hub.start()
    assert_gone(hub.pid)


def test_port_with_a_listener_is_a_startup_error() -> None:
    with socket.socket() as taken:
        taken.bind((transport.LOOPBACK, 0))
        taken.listen()
        hub = RemoteHub(port=taken.getsockname()[1])
        with pytest.raises(StartupError, match="already in use"):
            hub.start()
    assert hub.pid is None  # refused before starting anything


def test_port_bound_elsewhere_fails_in_the_hub_and_leaves_no_process() -> None:
    with socket.socket() as taken:  # bound, not listening: only the hub's bind can tell
        taken.bind((transport.LOOPBACK, 0))
        hub = RemoteHub(port=taken.getsockname()[1])
        with pytest.raises(StartupError, match="Address already in use"):
            hub.start()
    assert_gone(hub.pid)


def test_interrupt_while_starting_leaves_no_process(monkeypatch: pytest.MonkeyPatch) -> None:
    def interrupted(*_: object) -> bool:
        raise KeyboardInterrupt

    monkeypatch.setattr(remote_hub, "_accepts_connections", interrupted)
    hub = RemoteHub()
    with pytest.raises(KeyboardInterrupt):
        hub.start()
    assert_gone(hub.pid)


def test_shutdown_after_the_hub_is_gone() -> None:
    with RemoteHub() as hub:
        bus = open_bus(hub.bus_kwargs)
        raw = open_bus(hub.bus_kwargs)
    from can_remote.websocket import WebsocketClosed

    with pytest.raises(WebsocketClosed):  # not a can.CanError
        bus.recv(RECV_TIMEOUT_S)
    # The fact shutdown_bus exists for: python-can-remote's own shutdown raises here ...
    with pytest.raises(OSError):
        raw.shutdown()
    assert not raw._is_shutdown
    # ... and shutdown_bus does not, and leaves both marked shut down.
    shutdown_bus(raw)
    shutdown_bus(bus)
    shutdown_bus(bus)
    assert bus._is_shutdown and raw._is_shutdown


def test_shutdown_bus_is_bounded_when_the_hub_hangs() -> None:
    with RemoteHub() as hub:
        bus = open_bus(hub.bus_kwargs)
        assert hub.pid is not None
        os.kill(hub.pid, signal.SIGSTOP)  # RemoteBus.shutdown() alone would now wait forever
        try:
            shutdown_bus(bus, timeout_s=0.2)
        finally:
            os.kill(hub.pid, signal.SIGCONT)
        assert bus._is_shutdown


@pytest.mark.slow
def test_remote_hub_speed(hub: RemoteHub) -> None:
    """Round-trip latency and throughput between two processes (printed, never asserted)."""
    bus = open_bus(hub.bus_kwargs, receive_ids=[0x101, 0x123])
    ponger = child_python(PONGER, hub.url)
    try:
        assert ponger.stdout is not None
        assert ponger.stdout.readline().strip() == "ready"
        bus.send(frame(0x100, b"warmup"))  # the ponger's first reply proves it is serving
        assert bytes(recv(bus).data) == b"warmup"
        round_trips = []
        for i in range(1000):
            data = i.to_bytes(4, "big")
            start = time.perf_counter()
            bus.send(frame(0x100, data))
            assert bytes(recv(bus).data) == data
            round_trips.append(time.perf_counter() - start)
        bus.send(frame(0x100, b"stop"))
        assert ponger.wait(timeout=60) == 0

        n = 10_000
        sender = child_python(SENDER, hub.url, str(n))
        first = recv(bus)
        start = time.perf_counter()
        for _ in range(n - 1):
            recv(bus)
        elapsed = time.perf_counter() - start
        assert sender.wait(timeout=60) == 0
        assert first.arbitration_id == 0x123
    finally:
        ponger.kill()
        ponger.wait()
        shutdown_bus(bus)
    ms = sorted(1e3 * t for t in round_trips)
    print(
        f"\nremote hub round trip over {len(ms)} ping-pongs: "
        f"median {statistics.median(ms):.3f} ms, mean {statistics.fmean(ms):.3f} ms, "
        f"p90 {ms[899]:.3f} ms, p99 {ms[989]:.3f} ms, "
        f"max {ms[-1]:.3f} ms\nremote hub throughput, one sender to one receiver: "
        f"{(n - 1) / elapsed:.0f} frames/s received ({n} frames in {elapsed:.2f} s; the hub "
        f"carried twice that, the sender's other {n} frames being filtered out in the hub)"
    )


def test_a_socketcan_node_asks_for_a_large_receive_queue() -> None:
    """The kernel's default queue (~200 CAN frames) overflows in a second of a node stalled
    on a loaded host; a node's socket asks for RECEIVE_BUFFER_BYTES (forced as root, else up
    to rmem_max) and never fails on a socket that refuses. Checked on a UDP socket here (this
    kernel has no AF_CAN; the HIL tier runs it on vcan0)."""
    import socket

    from busnode.bus import RECEIVE_BUFFER_BYTES, enlarge_receive_buffer

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        before = sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        granted = enlarge_receive_buffer(sock, RECEIVE_BUFFER_BYTES)
        assert granted == sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert granted >= before
        if os.geteuid() == 0:  # forced: the kernel doubles the request for its bookkeeping
            assert granted >= RECEIVE_BUFFER_BYTES
    closed = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    closed.close()
    assert enlarge_receive_buffer(closed) == 0  # refused: best effort, no exception
    assert enlarge_receive_buffer(None) == 0
