"""The authenticated actuator link end to end: the gateway signs, the actuator verifies.

An attacker who knows the DBC (and so every E2E Data ID) forges corrections with a valid CRC,
the next alive counter, the right sync cycle and even the right freshness byte, during a
safe-driver lock-step run: the actuator must apply none of them, and every genuine correction.
A recorded correction sent again must be dropped too, and a replay of the whole log still
reproduces every byte, MACs included.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Sequence
from pathlib import Path

import can
import pytest

from busnode.bus import open_bus, shutdown_bus
from dbc.codec import ActuatorStatus, Codec, GatewayCorrection, SimSync
from dbc.e2e import Counter
from dbc.secoc import Authenticator, SecOCReceiver, VerifyStatus, load_key
from gateway.control_law import Method
from gateway.controller import load_bank
from rda.genuine import recover_freshness
from rda.replay import replay
from rda.wiring import NodePlan, build_nodes
from rda_base.units import RAD_PER_DEG
from tests.cli_util import assert_usage_error, rda

CODEC = Codec.default()
CORRECTION_ID = CODEC.frame_id(GatewayCorrection)
SYNC_ID = CODEC.frame_id(SimSync)
SPOOF_RAD = 3.0 * RAD_PER_DEG


class VirtualBuses:
    """Buses on one fresh python-can virtual channel, all shut down by :meth:`close`."""

    def __init__(self) -> None:
        self.channel = f"secoc-{uuid.uuid4().hex[:8]}"
        self.buses: list[can.BusABC] = []

    def open(self, ids: Sequence[int] | None) -> can.BusABC:
        bus = open_bus({"interface": "virtual", "channel": self.channel}, receive_ids=ids)
        self.buses.append(bus)
        return bus

    def close(self) -> None:
        for bus in self.buses:
            shutdown_bus(bus)


class Attacker:
    """On every SimSync, sends a forged correction before the gateway can answer, and replays
    the genuine correction it recorded for the previous cycle."""

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.counter = Counter()
        self.recorded: can.Message | None = None
        self.forged = 0
        self.replayed = 0
        self.sent_at: list[float] = []  #: time.monotonic() of each attack frame
        self.log: list[can.Message] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is None:
                continue
            self.log.append(msg)
            if msg.arbitration_id == CORRECTION_ID and not msg.is_extended_id:
                self.recorded = msg
            if msg.arbitration_id != SYNC_ID:
                continue
            decoded = CODEC.decode(msg)
            if decoded is None or not isinstance(decoded.frame, SimSync):
                continue
            k = decoded.frame.cycle
            data = bytearray(
                CODEC.encode(GatewayCorrection(SPOOF_RAD, True, k), self.counter.next()).data
            )
            data[4] = k & 0xFF  # the freshness the genuine k-th frame carries
            forged = can.Message(arbitration_id=CORRECTION_ID, data=data, is_extended_id=False)
            self.bus.send(forged)
            self.forged += 1
            self.sent_at.append(time.monotonic())
            if self.recorded is not None:
                self.bus.send(self.recorded)
                self.replayed += 1
                self.sent_at.append(time.monotonic())

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def test_forged_and_replayed_corrections_are_never_applied() -> None:
    buses = VirtualBuses()
    bus_for = buses.open

    try:
        attacker = Attacker(bus_for(None))
        plan = NodePlan(scenario="gentle-weave", duration_s=3.0, sync_timeout_s=30.0)
        gateway, vehicle = build_nodes(plan, bus_for, CODEC)
        stop = threading.Event()
        thread = threading.Thread(target=gateway.run, args=(stop,))
        thread.start()
        vehicle.run(threading.Event())
        vehicle_done = time.monotonic()
        stop.set()
        thread.join(timeout=30)
        attacker.stop()
    finally:
        buses.close()
    stats = vehicle.stats()
    secoc = stats["secoc"]
    genuine = gateway.stats()["sent"]["GatewayCorrection"] - 1  # less its last words
    assert attacker.forged == 300 and attacker.replayed >= 299
    assert secoc["ok"] >= genuine  # every genuine answer accepted (its last words too, if seen)
    rejected = sum(n for status, n in secoc.items() if status != "ok")
    # every correction the actuator read was classified; only the genuine ones were accepted
    assert stats["received"]["GatewayCorrection"] == sum(secoc.values())
    assert secoc["ok"] in (genuine, genuine + 1)  # + the last words, if read in time
    # the attack frames of the last cycles may come after the actuator stopped reading, and
    # the attacker's thread may lag the lock step by many cycles on a busy machine: those
    # sent before the car stopped, less the last few cycles', were all read and refused
    sent = attacker.forged + attacker.replayed
    assert len(attacker.sent_at) == sent
    before_end = sum(1 for t in attacker.sent_at if t < vehicle_done)
    assert before_end - 8 <= rejected <= sent
    # a forgery that came after the genuine frame of its cycle is refused as REPLAYED, one
    # that came first fails its MAC
    assert secoc["auth_failed"] + secoc["replayed"] == rejected and secoc["auth_failed"] > 0
    applied = [
        d.frame.delta_applied_rad
        for m in attacker.log
        if (d := CODEC.decode(m)) is not None and isinstance(d.frame, ActuatorStatus)
    ]
    assert len(applied) == 300 and set(applied) == {0.0}  # not one cycle with a forged angle
    # every cycle answered: an angle once ACTIVE, a release (GWC_Active 0) while arming
    assert stats["commands_applied"] == 300 and stats["sync_timeouts"] == 0
    # the safe driver gets exactly zero: no forged 3 deg ever reached the wheel
    assert vehicle.sim.actuator.output.delta_applied_rad == 0.0
    modes = gateway.stats()["mode_cycles"]
    assert stats["inactive_corrections"] == modes["INIT"] + modes["STANDBY"] > 0  # arming
    assert modes["ACTIVE"] + stats["inactive_corrections"] == stats["commands_applied"]


def test_replay_recomputes_the_macs_from_any_starting_freshness(tmp_path: Path) -> None:
    """A gateway resumed from a freshness file starts far from 0; the replay finds where from
    the first logged MAC and reproduces every byte."""
    from dbc.freshness import FreshnessFile

    (tmp_path / "fv").write_text("70000\n")
    buses = VirtualBuses()
    bus_for = buses.open

    try:
        log_bus = bus_for(None)
        gateway, vehicle = build_nodes(NodePlan(scenario="fig10", duration_s=2.0), bus_for, CODEC)
        store = FreshnessFile(tmp_path / "fv")
        gateway._freshness_file = store
        gateway.secoc.freshness = store.start
        vehicle.secoc.resynchronise(store.start - 1)  # the actuator knew the old run
        stop = threading.Event()
        thread = threading.Thread(target=gateway.run, args=(stop,))
        thread.start()
        vehicle.run(threading.Event())
        stop.set()
        thread.join(timeout=30)
        frames = []
        while (msg := log_bus.recv(timeout=0.2)) is not None:
            frames.append(msg)
    finally:
        buses.close()
    assert vehicle.stats()["secoc"]["ok"] >= 200
    assert int((tmp_path / "fv").read_text()) == gateway.secoc.freshness
    first = next(m for m in frames if m.arbitration_id == CORRECTION_ID)
    assert recover_freshness(Authenticator(load_key()), bytes(first.data)) == 70000
    result = replay(frames, CODEC, load_bank(), Method.PROPOSED)
    assert result.ok, result.mismatches[:3]


def test_a_receiver_with_another_key_accepts_nothing() -> None:
    from dbc.secoc import SecOCSender

    sender = SecOCSender(Authenticator(load_key()))
    receiver = SecOCReceiver(Authenticator(bytes(range(16))))
    msg = CODEC.encode(GatewayCorrection(0.001, True), 0)
    for _ in range(50):
        assert receiver.verify(sender.secure(msg.data[:4])) is not VerifyStatus.OK


@pytest.mark.parametrize("node", ["gateway", "vehicle"])
def test_a_bad_key_file_is_a_one_line_error(tmp_path: Path, node: str) -> None:
    key = tmp_path / "key"
    key.write_text("not hex at all\n")
    out = rda(node, "-i", "virtual", "-c", "x", "--secoc-key-file", str(key), "--duration", "0.1")
    assert_usage_error(out, "key")


def _run_with_state(
    tmp_path: Path, scenario: str, inject: list[can.Message] | None = None
) -> tuple[list[can.Message], dict[str, object]]:
    """One lock-step run whose gateway and actuator keep their freshness in ``tmp_path``;
    ``inject`` (recorded corrections) is sent onto the bus, a few per cycle, during the run."""
    from dbc.freshness import FreshnessFile

    buses = VirtualBuses()
    bus_for = buses.open

    pending = list(inject or [])
    frames: list[can.Message] = []
    try:
        log_bus = bus_for(None)
        attacker = bus_for(None)
        gateway, vehicle = build_nodes(NodePlan(scenario=scenario, duration_s=2.0), bus_for, CODEC)
        sender_state = FreshnessFile(tmp_path / "gateway.fv")
        gateway._freshness_file = sender_state
        gateway.secoc.freshness = sender_state.start
        vehicle._secoc_state = FreshnessFile(tmp_path / "actuator.fv", -1)
        vehicle.secoc.resynchronise(vehicle._secoc_state.start)
        stop = threading.Event()

        def replay_attack() -> None:
            while pending and not stop.is_set():
                msg = attacker.recv(timeout=0.05)
                if msg is not None and msg.arbitration_id == SYNC_ID:
                    for _ in range(2):
                        if pending:
                            attacker.send(pending.pop(0))

        threads = [threading.Thread(target=gateway.run, args=(stop,)),
                   threading.Thread(target=replay_attack)]  # fmt: skip
        for t in threads:
            t.start()
        vehicle.run(threading.Event())
        stop.set()
        for t in threads:
            t.join(timeout=30)
        while (msg := log_bus.recv(timeout=0.2)) is not None:
            frames.append(msg)
    finally:
        buses.close()
    return frames, vehicle.stats()


def test_a_recording_of_an_earlier_drive_is_refused_by_a_restarted_car(tmp_path: Path) -> None:
    """Drive 1 (fig10, it corrects) is recorded. Drive 2 (a safe driver) restarts both nodes
    from their freshness files while an attacker plays drive 1's corrections onto the bus:
    the actuator accepts drive 2's every correction and none of drive 1's."""
    first, _ = _run_with_state(tmp_path, "fig10")
    recorded = [m for m in first if m.arbitration_id == CORRECTION_ID]
    assert len(recorded) >= 200
    second, stats = _run_with_state(tmp_path, "gentle-weave", inject=recorded[:300])
    secoc = stats["secoc"]
    assert isinstance(secoc, dict) and secoc["ok"] >= 200
    injected = sum(1 for m in second if m.arbitration_id == CORRECTION_ID) - secoc["ok"]
    assert injected > 100 and sum(n for k, n in secoc.items() if k != "ok") >= injected - 2
    applied = {
        d.frame.delta_applied_rad
        for m in second
        if (d := CODEC.decode(m)) is not None and isinstance(d.frame, ActuatorStatus)
    }
    assert applied == {0.0}


@pytest.mark.parametrize("node", ["gateway", "vehicle"])
def test_a_freshness_file_at_the_end_of_its_64_bits_is_one_line(
    tmp_path: Path, node: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """2^64 - 1 in the gateway's file sent one frame and then died in two tracebacks (the
    counter exhausted); above 2^64 the car's state file was a traceback too. A run now
    starts only with 2^40 values left, centuries of frames at 100 Hz."""
    monkeypatch.setenv("RDA_SECOC_KEY", "00112233445566778899aabbccddeeff")  # no key warning
    option = "--freshness-file" if node == "gateway" else "--secoc-state-file"
    for value in (2**64 - 1, 10**29):
        path = tmp_path / f"{node}-{value}.txt"
        path.write_text(f"{value}\n")
        out = rda(node, "-i", "virtual", "-c", f"f-{uuid.uuid4().hex[:8]}", "--duration", "0.1",
                  option, str(path), timeout=60)  # fmt: skip
        assert_usage_error(out, str(path), "below 2^64 - 2^40", "change the key")


def test_a_freshness_file_that_is_not_a_number_is_not_echoed(tmp_path: Path) -> None:
    """``--freshness-file /etc/passwd`` printed the file's first line in its error."""
    from dbc.freshness import FreshnessFile
    from rda_base.errors import ConfigError

    path = tmp_path / "not-a-number"
    path.write_text("root:x:0:0:root:/root:/bin/bash\n")
    with pytest.raises(ConfigError, match="expected one non-negative integer") as err:
        FreshnessFile(path)
    assert "root" not in str(err.value).replace(str(path), "")
    assert path.read_text().startswith("root:x")  # and the file is left as it was
