"""The codec's frames (:class:`dbc.can_frame.CanFrame`) copy as :class:`can.Message` does,
only cheaper: every field equal, nothing mutable shared, and python-can's buses and log
writers take them as messages."""

from __future__ import annotations

import copy

import can
import pytest

from dbc.can_frame import CanFrame
from dbc.codec import Codec, SteeringAngle

FIELDS = [name for name in can.Message.__slots__ if name != "__weakref__"]


def a_frame(**overrides: object) -> CanFrame:
    fields: dict[str, object] = {
        "timestamp": 12.5, "arbitration_id": 0x1ABCDEF, "is_extended_id": True,
        "channel": "vcan0", "data": bytearray(b"\x01\x02\x03\x04\x05\x06\x07\x08"),
        "is_rx": False, "is_fd": False,
    }  # fmt: skip
    fields.update(overrides)
    return CanFrame(**fields)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "frame",
    [
        a_frame(),
        a_frame(channel=None, is_extended_id=False, arbitration_id=0x123, is_rx=True),
        a_frame(channel=3),
        a_frame(channel=[1, 2]),  # python-can allows a sequence of channel numbers
        a_frame(
            is_fd=True, bitrate_switch=True, error_state_indicator=True, data=bytearray(range(64))
        ),
        a_frame(is_remote_frame=True, data=None, dlc=4),
        a_frame(is_error_frame=True),
    ],
    ids=["extended", "standard-rx", "channel-int", "channel-list", "fd", "remote", "error"],
)
def test_deepcopy_equals_can_messages_own(frame: CanFrame) -> None:
    ours = copy.deepcopy(frame)
    theirs = can.Message.__deepcopy__(frame, {})
    assert type(ours) is CanFrame
    for name in FIELDS:  # every slot python-can has, so a new one would show up here
        assert getattr(ours, name) == getattr(theirs, name), name
    assert ours.equals(frame, timestamp_delta=None)
    assert ours.data is not frame.data  # nothing mutable is shared
    if isinstance(frame.channel, list):
        assert ours.channel is not frame.channel
    before = bytes(frame.data)
    ours.data.append(0xAA)
    assert bytes(frame.data) == before


def test_the_codec_makes_them_and_a_virtual_bus_delivers_equal_copies() -> None:
    codec = Codec.default()
    sent = codec.encode(SteeringAngle(delta_driver_rad=0.1), 3)
    assert isinstance(sent, CanFrame) and isinstance(sent, can.Message)
    a = can.Bus(interface="virtual", channel="can-frame-test")
    b = can.Bus(interface="virtual", channel="can-frame-test")
    try:
        a.send(sent)
        got = b.recv(timeout=5.0)
    finally:
        a.shutdown()
        b.shutdown()
    assert got is not None and got is not sent and got.data is not sent.data
    assert (got.arbitration_id, bytes(got.data), got.dlc) == (
        sent.arbitration_id, bytes(sent.data), sent.dlc,
    )  # fmt: skip
    decoded = codec.decode(got)
    assert decoded is not None and decoded.frame == codec.decode(sent).frame  # type: ignore[union-attr]
