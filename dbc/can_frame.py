"""The :class:`can.Message` the codec makes: the same message, cheaper to copy.

python-can's ``virtual`` bus (the in-process lock step, and the remote hub's channel) hands
every receiver its own copy of each frame it sends, made with :func:`copy.deepcopy`.
``Message.__deepcopy__`` builds the copy through ``Message.__init__`` and copies ``data``
through pickle's reduce protocol: ~4.5 us a frame on the project's machine, paid ~12 times a
lock-step period. A frame's fields are immutable values and one flat ``bytearray`` (and a
channel, a name or a number), so a copy of every field with a fresh ``bytearray`` of the
data is the same deep copy: ~1 us.

Everything else is :class:`can.Message`'s own: equality, ``repr``, the log writers, the buses.
"""

from __future__ import annotations

from copy import deepcopy
from typing import Any

import can

__all__ = ["CanFrame"]


class CanFrame(can.Message):
    """A :class:`can.Message` whose :func:`copy.deepcopy` copies the fields directly."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict[int, Any] | None) -> CanFrame:
        copy = CanFrame.__new__(CanFrame)
        copy.timestamp = self.timestamp
        copy.arbitration_id = self.arbitration_id
        copy.is_extended_id = self.is_extended_id
        copy.is_remote_frame = self.is_remote_frame
        copy.is_error_frame = self.is_error_frame
        channel = self.channel  # a name or a number as python-can sets it; else copied deep
        if not (channel is None or isinstance(channel, str | int)):
            channel = deepcopy(channel, memo)
        copy.channel = channel
        copy.dlc = self.dlc
        copy.data = bytearray(self.data)
        copy.is_fd = self.is_fd
        copy.is_rx = self.is_rx
        copy.bitrate_switch = self.bitrate_switch
        copy.error_state_indicator = self.error_state_indicator
        return copy
