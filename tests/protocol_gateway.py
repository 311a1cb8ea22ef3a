"""A gateway of someone else's, written from ``docs/protocol.md`` and ``dbc/rda.dbc`` alone.

    python tests/protocol_gateway.py --channel ws://127.0.0.1:PORT/ [--idle-exit S]

It imports none of this project's packages: only python-can, cantools, autosar-e2e
(``e2e``), cryptography and the standard library. It does nothing to the car: a hello until
the first SimSync, then for each SimSync(k) a GatewayStatus every 10th cycle and a
GatewayCorrection of 0.0 answering k, E2E-protected and SecOC-secured as the document says,
and last words when no SimSync came for ``--idle-exit`` seconds. At its end it prints one
JSON line of what it did, and of which project packages it found loaded (none, or the test
fails). ``tests/test_protocol_doc.py`` runs it against ``rda vehicle``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools
from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC
from e2e.crc import calculate_crc8_h2f

DBC = Path(__file__).resolve().parent.parent / "dbc" / "rda.dbc"
#: RFC 4493's example key: the development key both nodes use without RDA_SECOC_KEY
KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
CORRECTION, SYNC = 0x100, 0x500
OFF, PASSIVE, DISABLED = 0, 6, 1  #: the DBC's VAL_ of GWS_Mode and GWS_ModeReason
#: the project's own packages, none of which this node may load
PROJECT = {"rda", "dbc", "gateway", "vehicle_sim", "busnode", "timing", "vehicle_model",
           "rda_base", "controller_design"}  # fmt: skip


class Wire:
    """E2E profile 2 for every frame, and SecOC for the correction (docs/protocol.md)."""

    def __init__(self) -> None:
        db = cantools.database.load_file(str(DBC))
        assert isinstance(db, cantools.database.can.Database)
        self.db = db
        self.ids = {m.frame_id: self._data_ids(m) for m in db.messages}
        self.counters: dict[int, int] = {}
        self.freshness = 0

    @staticmethod
    def _data_ids(msg: cantools.database.can.Message) -> bytes:
        """The DBC's custom attribute, which cantools does not read into ``msg.autosar``."""
        assert msg.dbc is not None
        return bytes.fromhex(str(msg.dbc.attributes["E2EDataIDList"].value).replace(" ", ""))

    def crc(self, frame_id: int, data: bytes | bytearray) -> int:
        end = 4 if frame_id == CORRECTION else 8  # the correction's CRC: bytes 1..3 only
        data_id = self.ids[frame_id][data[1] & 0x0F]
        return calculate_crc8_h2f(bytes(data[1:end]) + bytes((data_id,)))

    def frame(self, name: str, signals: dict[str, Any]) -> can.Message:
        msg = self.db.get_message_by_name(name)
        counter = self.counters.get(msg.frame_id, 0)
        self.counters[msg.frame_id] = (counter + 1) % 16
        values = {s.name: 0 for s in msg.signals} | signals
        values |= {s.name: counter for s in msg.signals if s.name.endswith("_Counter")}
        data = bytearray(msg.encode(values, scaling=True, strict=True))
        data[0] = self.crc(msg.frame_id, data)
        if msg.frame_id == CORRECTION:  # SecOC: the CRC first, the MAC covers it
            mac = CMAC(algorithms.AES(KEY))
            mac.update(b"\x01\x00" + bytes(data[:4]) + self.freshness.to_bytes(8, "big"))
            data[4] = self.freshness & 0xFF
            data[5:8] = mac.finalize()[:3]
            self.freshness += 1
        return can.Message(arbitration_id=msg.frame_id, data=data, is_extended_id=False)

    def status(self, mode: int) -> can.Message:
        return self.frame("GatewayStatus", {"GWS_Mode": mode, "GWS_ModeReason": DISABLED})

    def sync_cycle(self, msg: can.Message) -> int | None:
        """SimSync(k)'s k, if the frame is one and intact."""
        data = bytes(msg.data)
        if msg.arbitration_id != SYNC or len(data) != 8 or data[0] != self.crc(SYNC, data):
            return None
        decoded = self.db.get_message_by_frame_id(SYNC).decode(data)
        assert isinstance(decoded, dict)
        cycle = decoded["SYNC_Cycle"]
        assert isinstance(cycle, int)
        return cycle


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--channel", required=True, help="the hub, ws://127.0.0.1:PORT/")
    parser.add_argument("--idle-exit", type=float, default=2.0, metavar="S")
    args = parser.parse_args()
    wire = Wire()
    bus = can.Bus(interface="remote", channel=args.channel)
    hellos = answered = 0
    first: int | None = None
    last: int | None = None
    try:
        next_hello = heard = time.monotonic()
        while True:
            now = time.monotonic()
            if last is None and now >= next_hello:  # step 1: a hello every 100 ms
                bus.send(wire.status(OFF))
                hellos += 1
                next_hello += 0.1
            if last is not None and now - heard > args.idle_exit:
                break  # step 7: no frame says the run is over
            msg = bus.recv(timeout=0.05)
            k = None if msg is None else wire.sync_cycle(msg)
            if k is None:
                continue
            if k % 10 == 0:  # step 3: the status before the answer
                bus.send(wire.status(PASSIVE))
            bus.send(wire.frame("GatewayCorrection", {"GWC_SyncCycle": k % 256}))
            answered += 1
            first = k if first is None else first
            last, heard = k, time.monotonic()
        bus.send(wire.frame("GatewayCorrection", {"GWC_SyncCycle": (last or 0) % 256}))
        bus.send(wire.status(OFF))
    finally:
        bus.shutdown()
    done = {
        "hellos": hellos, "answered": answered, "first": first, "last": last,
        "project_modules": sorted({m.split(".")[0] for m in sys.modules} & PROJECT),
    }  # fmt: skip
    print(json.dumps(done), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
