"""Smoke tests of the HIL tier: real frames through the kernel's vcan0 and its CAN filters."""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import time
from typing import TYPE_CHECKING

import can
import pytest
from can.interfaces.socketcan import SocketcanBus

if TYPE_CHECKING:
    from tests.hil.conftest import Candump

pytestmark = pytest.mark.hil_run("smoke")  # one lane (tests/hil/conftest.py)

N_FRAMES = 100
RECV_DEADLINE_S = 120.0  # a fresh Python importing python-can takes seconds under emulation

#: run in its own process, so the frames cross a real process boundary through the kernel
SENDER = """
import sys, can
channel, count = sys.argv[1], int(sys.argv[2])
with can.Bus(interface="socketcan", channel=channel) as bus:
    for i in range(count):
        extended = i % 2 == 1
        arbitration_id = (0x1ABC_DE00 + i) if extended else (0x100 + i)
        data = bytes((i + k) & 0xFF for k in range(i % 9))
        bus.send(can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data))
"""


def expected_frame(i: int) -> tuple[int, bool, bytes]:
    """Frame ``i`` of :data:`SENDER`, as (id, extended, data), written out independently."""
    if i % 2:
        return 0x1ABCDE00 + i, True, bytes((i + k) % 256 for k in range(i % 9))
    return 0x100 + i, False, bytes((i + k) % 256 for k in range(i % 9))


def as_tuple(msg: can.Message) -> tuple[int, bool, bytes]:
    return msg.arbitration_id, msg.is_extended_id, bytes(msg.data)


def test_frames_from_another_process_arrive_and_are_logged(
    vcan_channel: str, candump: Candump
) -> None:
    expected = [expected_frame(i) for i in range(N_FRAMES)]
    with can.Bus(interface="socketcan", channel=vcan_channel) as bus:
        sender = subprocess.Popen(
            [sys.executable, "-c", SENDER, vcan_channel, str(N_FRAMES)],
            stderr=subprocess.PIPE,
        )
        received: list[tuple[int, bool, bytes]] = []
        deadline = time.monotonic() + RECV_DEADLINE_S
        try:
            while len(received) < N_FRAMES and time.monotonic() < deadline:
                msg = bus.recv(timeout=1.0)
                if msg is not None:
                    received.append(as_tuple(msg))
            _, err = sender.communicate(timeout=RECV_DEADLINE_S)
        finally:
            if sender.poll() is None:
                sender.kill()
                sender.wait()
    assert sender.returncode == 0, err.decode()
    assert received == expected

    log = candump.stop()
    logged = [as_tuple(m) for m in can.LogReader(log)]
    assert logged == expected, f"candump log {log}"


def _raw_ids(sock: socket.socket) -> list[int]:
    """Drain a SocketCAN raw socket directly, without python-can: ids as the kernel gave them."""
    sock.settimeout(0.5)
    ids: list[int] = []
    while True:
        try:
            frame = sock.recv(16)
        except TimeoutError:
            return ids
        (can_id,) = struct.unpack_from("=I", frame)
        ids.append(can_id)


def test_kernel_receive_filter_passes_only_the_filtered_id(
    vcan_channel: str, candump: Candump
) -> None:
    wanted = 0x200
    sent = [
        can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x01"),
        can.Message(arbitration_id=wanted, is_extended_id=False, data=b"\x02"),
        can.Message(arbitration_id=0x300, is_extended_id=False, data=b"\x03"),
        can.Message(arbitration_id=wanted, is_extended_id=True, data=b"\x04"),  # 29-bit 0x200
        can.Message(arbitration_id=0x201, is_extended_id=False, data=b"\x05"),
        can.Message(arbitration_id=wanted, is_extended_id=False, data=b"\x06"),
    ]
    only_wanted = [{"can_id": wanted, "can_mask": 0x7FF, "extended": False}]
    with (
        can.Bus(interface="socketcan", channel=vcan_channel, can_filters=only_wanted) as api,
        can.Bus(interface="socketcan", channel=vcan_channel, can_filters=only_wanted) as raw,
        can.Bus(interface="socketcan", channel=vcan_channel) as everything,
        can.Bus(interface="socketcan", channel=vcan_channel) as sender,
    ):
        for frame in sent:
            sender.send(frame)

        got = []
        while (msg := api.recv(timeout=2.0)) is not None:
            got.append(as_tuple(msg))
        assert got == [(wanted, False, b"\x02"), (wanted, False, b"\x06")]

        # read past python-can: the kernel itself must have dropped the other frames
        assert isinstance(raw, SocketcanBus)
        assert _raw_ids(raw.socket) == [wanted, wanted]

        all_ids = []
        while (msg := everything.recv(timeout=2.0)) is not None:
            all_ids.append(msg.arbitration_id)
        assert all_ids == [m.arbitration_id for m in sent]

    logged = [as_tuple(m) for m in can.LogReader(candump.stop())]
    assert logged == [as_tuple(m) for m in sent]


def test_the_guest_runs_the_node_modules_the_host_asked_for() -> None:
    """``make hil`` sets ``RDA_COMPILED=1`` and the runner passes it on: the guest, which
    shares the checkout, loads the host's mypyc build (``rda_base/compiled.py``); without
    the variable, the build is used exactly when it is current."""
    import gateway.node  # noqa: F401  (decides for this process)
    from rda_base import compiled

    wanted, status = os.environ.get(compiled.ENV), compiled.STATUS
    if wanted == "1":
        assert status == "compiled"
    elif wanted == "0":
        assert status == f"off ({compiled.ENV}=0)"
    else:
        assert status == compiled.check_build(compiled.BUILD_DIR, compiled.ROOT)[0]
