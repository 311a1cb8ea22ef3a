"""A third participant on the bus: the attacker of ``spoof``, ``replay`` and ``flood`` faults.

It listens to everything, learns from what it sees, and acts on every SimSync whose simulated
time (``cycle x period``) is inside one of its windows (see :mod:`rda.faults`):

``spoof``
    a forged GatewayCorrection for that cycle, built as someone who read the DBC would: a
    valid E2E CRC, the alive counter after the last genuine one, the right sync cycle, the
    freshness byte after the last genuine one. Only the MAC is wrong: there is no key.
``replay``
    genuine GatewayCorrection frames recorded from ``from`` seconds on, sent again byte for
    byte, one per cycle in the order they were recorded.
``flood``
    ``n`` frames per cycle on one ID (``0x000`` wins every arbitration) or on random IDs no
    node uses (``foreign``), random data and DLC.

The frames it sends are in the run's log like every other; :attr:`Attacker.sent` counts them.
"""

from __future__ import annotations

import collections
import random
import threading
from collections.abc import Sequence
from typing import Final

import can

from dbc.codec import FRAME_TYPES, Codec, GatewayCorrection, SimSync
from dbc.secoc import AUTHENTIC_LENGTH
from rda_base.units import RAD_PER_DEG
from vehicle_sim.faults import FaultWindow

__all__ = ["Attacker"]

_FOREIGN_RANGE: Final = (0x600, 0x7FF)  # IDs the DBC leaves free


class Attacker:
    """The attacker; :meth:`on_message` is its whole logic (tests call it directly).

    Parameters
    ----------
    windows
        Its faults (kinds ``spoof``, ``replay``, ``flood``).
    codec
        The wire contract it read.
    period_s
        The lock-step period: a SimSync of cycle k is at ``k * period_s``.
    seed
        The flood's random data (runs are repeatable).
    """

    def __init__(
        self, windows: Sequence[FaultWindow], codec: Codec, period_s: float, seed: int = 9
    ) -> None:
        self.windows = tuple(windows)
        self.codec = codec
        self.period_s = period_s
        self._rng = random.Random(seed)
        self._correction_id = codec.frame_id(GatewayCorrection)
        self._sync_id = codec.frame_id(SimSync)
        self._used_ids = {codec.frame_id(t) for t in _all_types()}
        self._last_genuine: can.Message | None = None
        self._recorded: list[can.Message] = []
        self._replay_next = 0
        self._sync_t_s = 0.0  # the time of the last SimSync seen
        #: frames sent per fault spec, and per ID
        self.sent: dict[str, int] = {w.text: 0 for w in self.windows}
        self.sent_ids: collections.Counter[int] = collections.Counter()
        self._replay_from = min(
            (float(w.options["from"]) for w in self.windows if w.kind == "replay"), default=None
        )

    def on_message(self, msg: can.Message) -> list[can.Message]:
        """Learn from one frame seen on the bus; return what to send now."""
        if msg.is_extended_id or msg.is_error_frame:
            return []
        if msg.arbitration_id == self._correction_id:
            self._learn(msg)
            return []
        if msg.arbitration_id != self._sync_id:
            return []
        decoded = self.codec.decode(msg)
        if decoded is None or not decoded.ok or not isinstance(decoded.frame, SimSync):
            return []
        k = decoded.frame.cycle
        t_s = k * self.period_s
        self._sync_t_s = t_s
        out: list[can.Message] = []
        for window in self.windows:
            if not window.active(t_s):
                continue
            frames = self._act(window, k)
            self.sent[window.text] += len(frames)
            self.sent_ids.update(f.arbitration_id for f in frames)
            out += frames
        return out

    def _learn(self, msg: can.Message) -> None:
        if len(msg.data) != 8:
            return
        self._last_genuine = msg
        if self._replay_from is not None and self._sync_t_s >= self._replay_from - 1e-9:
            self._recorded.append(msg)

    def _act(self, window: FaultWindow, k: int) -> list[can.Message]:
        if window.kind == "spoof":
            return [self._forge(float(window.options["angle"]) * RAD_PER_DEG, k)]
        if window.kind == "replay":
            if self._replay_next >= len(self._recorded):
                return []
            msg = self._recorded[self._replay_next]
            self._replay_next += 1
            return [_copy(msg)]
        n = int(window.options["n"])
        target = window.options["id"].lower()
        frames = []
        for _ in range(n):
            if target == "foreign":
                fid = self._rng.randint(*_FOREIGN_RANGE)
                while fid in self._used_ids:
                    fid = self._rng.randint(*_FOREIGN_RANGE)
            else:
                fid = int(target, 16)
            dlc = self._rng.randint(0, 8)
            data = bytes(self._rng.getrandbits(8) for _ in range(dlc))
            frames.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        return frames

    def _forge(self, angle_rad: float, k: int) -> can.Message:
        last = self._last_genuine
        counter = ((last.data[1] & 0x0F) + 1) & 0x0F if last is not None else 0
        msg = self.codec.encode(GatewayCorrection(angle_rad, True, k), counter)
        data = msg.data
        freshness = ((last.data[AUTHENTIC_LENGTH] + 1) & 0xFF) if last is not None else 0
        data[AUTHENTIC_LENGTH] = freshness
        data[AUTHENTIC_LENGTH + 1 :] = bytes(self._rng.getrandbits(8) for _ in range(3))
        return msg

    # ------------------------------------------------------------------ on a bus
    def run(self, bus: can.BusABC, stop: threading.Event) -> None:
        """Listen on ``bus`` and act, until ``stop``. Its own frames are not received back on
        python-can's buses (``receive_own_messages`` is off), so it never learns from them."""
        while not stop.is_set():
            try:
                msg = bus.recv(timeout=0.05)
            except (can.CanError, OSError):
                return
            if msg is None:
                continue
            for out in self.on_message(msg):
                try:
                    bus.send(out)
                except (can.CanError, OSError):
                    return


def _copy(msg: can.Message) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id, data=bytes(msg.data), is_extended_id=False
    )


def _all_types() -> tuple[type, ...]:
    return FRAME_TYPES
