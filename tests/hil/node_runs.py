"""One run of the two node processes on vcan0, as the HIL tier keeps it.

``tests/hil/test_hil_nodes.py`` makes the runs in the guest (gateway and vehicle as processes
in lock step, a real ``candump -L`` recording) and writes each one's record, with the nodes'
own stats, to ``OUT/runs/NAME/run.json`` (:meth:`NodeRun.save`); its candump log is
``OUT/candump/NAME.log``. The checks that need only the log and the stats
(``tests/hil/logs/``) read the same record back on the host once the VM has exited
(:meth:`NodeRun.load`), where decoding a whole log costs 0.1 s instead of several seconds of
the emulated CPUs the runs share.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from dbc.codec import (
    ActuatorStatus,
    CameraLane,
    Codec,
    GatewayCorrection,
    GatewayStatus,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from tests.hil.helpers import MARKER_ID

__all__ = [
    "CODEC", "DT_S", "GATEWAY_READS", "GATEWAY_SENDS", "ID", "STEPS", "VEHICLE_SENDS",
    "NodeRun", "frame_key", "record_path",
]  # fmt: skip

CODEC = Codec.default()
DT_S = CODEC.cycle_time_s(GatewayCorrection)
STEPS = 1500  #: fig9 and fig10 are 15 s: 1500 cycles of 10 ms
ID = {t: CODEC.frame_id(t) for t in (
    GatewayCorrection, SteeringAngle, ActuatorStatus, VehicleSpeed, CameraLane, GatewayStatus,
    SimSync, SimTruth,
)}  # fmt: skip
VEHICLE_SENDS = (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus, SimTruth, SimSync)
GATEWAY_SENDS = (GatewayCorrection, GatewayStatus)
GATEWAY_READS = (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus, SimSync)
RECORD = "run.json"


def record_path(out: Path, name: str) -> Path:
    """Where run ``name`` of the tier whose artefacts are in ``out`` keeps its record."""
    return out / "runs" / name / RECORD


def frame_key(msg: can.Message) -> tuple[int, bool, bytes]:
    return msg.arbitration_id, msg.is_extended_id, bytes(msg.data)


def _hex(msg: can.Message) -> str:
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex()}"


def _from_hex(text: str) -> can.Message:
    can_id, data = text.split("#")
    return can.Message(arbitration_id=int(can_id, 16), is_extended_id=False,
                       data=bytes.fromhex(data))  # fmt: skip


@dataclass
class NodeRun:
    name: str
    scenario: str
    log_path: Path
    frames: list[can.Message]
    gateway: dict[str, Any]
    vehicle: dict[str, Any]
    filters_before: list[tuple[int, int]]
    filters_during: list[tuple[int, int]]
    receive_all_before: int
    receive_all_during: int
    injected: list[can.Message]
    notes: dict[str, Any]
    wall_s: float

    def node_frames(self) -> list[can.Message]:
        """The frames the nodes sent: without markers, the flood and the injected frames."""
        injected = {frame_key(m) for m in self.injected}
        return [
            m
            for m in self.frames
            if CODEC.frame_type(m.arbitration_id) is not None and frame_key(m) not in injected
        ]

    def marker_index(self, tag: str) -> int:
        """Where the barrier ``tag`` is in the log."""
        for i, m in enumerate(self.frames):
            if m.arbitration_id == MARKER_ID and bytes(m.data) == tag.encode():
                return i
        raise AssertionError(f"no marker {tag!r} in {self.log_path}")

    def save(self, out: Path) -> Path:
        """Write the record (everything but the frames, which are the log) for :meth:`load`."""
        record = {
            "name": self.name, "scenario": self.scenario,
            "log": str(self.log_path.relative_to(out)), "frames_logged": len(self.frames),
            "wall_s": self.wall_s, "notes": self.notes,
            "injected": [_hex(m) for m in self.injected],
            "gateway": self.gateway, "vehicle": self.vehicle,
            "filters_before": self.filters_before, "filters_during": self.filters_during,
            "receive_all_before": self.receive_all_before,
            "receive_all_during": self.receive_all_during,
        }  # fmt: skip
        path = record_path(out, self.name)
        path.write_text(json.dumps(record, indent=1, default=str) + "\n")
        return path

    @classmethod
    def load(cls, out: Path, name: str) -> NodeRun:
        """Run ``name`` from the artefacts in ``out``: its record and its candump log."""
        path = record_path(out, name)
        try:
            record = json.loads(path.read_text())
        except FileNotFoundError:
            raise AssertionError(
                f"no record of the run {name!r} at {path}: it did not run, or failed, in "
                "this tier's guest phase"
            ) from None
        missing = {"name", "log", "frames_logged", "gateway", "vehicle"} - set(record)
        assert not missing, f"{path} is not a record of this code's runs: no {sorted(missing)}"
        log = out / record["log"]
        frames = list(can.LogReader(str(log)))
        assert len(frames) == record["frames_logged"], f"{log} changed since the run"
        return cls(
            record["name"], record["scenario"], log, frames, record["gateway"],
            record["vehicle"], [(int(i), int(m)) for i, m in record["filters_before"]],
            [(int(i), int(m)) for i, m in record["filters_during"]], record["receive_all_before"],
            record["receive_all_during"], [_from_hex(t) for t in record["injected"]],
            record["notes"], record["wall_s"],
        )  # fmt: skip
