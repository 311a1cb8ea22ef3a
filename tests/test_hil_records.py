"""The record a HIL node run leaves for the checks of its log on the host
(``tests/hil/node_runs.py``): what the guest writes, the host reads back. No vcan needed."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from dbc.codec import GatewayCorrection, SimSync
from tests.hil.helpers import MARKER_ID
from tests.hil.node_runs import CODEC, ID, NodeRun, record_path


def write_log(path: Path, messages: list[can.Message]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with can.Logger(str(path), channel="vcan0") as writer:
        for i, msg in enumerate(messages):
            msg.timestamp = 1000.0 + i * 0.01
            writer.on_message_received(msg)


def a_run(out: Path) -> NodeRun:
    injected = can.Message(arbitration_id=ID[GatewayCorrection], is_extended_id=False,
                           data=bytes.fromhex("00112233445566ff"))  # fmt: skip
    marker = can.Message(arbitration_id=MARKER_ID, is_extended_id=False, data=b"spoof")
    frames = [
        CODEC.encode(SimSync(0), 0), marker, injected,
        CODEC.encode(GatewayCorrection(0.01, True, 0), 0),
    ]  # fmt: skip
    log = out / "candump" / "fig10.log"
    write_log(log, frames)
    (out / "runs" / "fig10").mkdir(parents=True)
    return NodeRun(
        "fig10", "fig10", log, list(can.LogReader(str(log))),
        {"sent": {"GatewayCorrection": 1}, "send_errors": 0},
        {"sent": {"SimSync": 1}, "cycles": 1},
        [(0x110, 0x7FF)], [(0x110, 0x7FF), (0x100, 0x7FF)], 1, 1,
        [injected], {"spoof_after_cycle": 0}, 12.5,
    )  # fmt: skip


def test_a_record_reads_back_as_the_run_that_wrote_it(tmp_path: Path) -> None:
    run = a_run(tmp_path)
    path = run.save(tmp_path)
    assert path == record_path(tmp_path, "fig10")
    back = NodeRun.load(tmp_path, "fig10")
    assert (back.name, back.scenario, back.log_path) == (run.name, run.scenario, run.log_path)
    assert (back.gateway, back.vehicle, back.notes) == (run.gateway, run.vehicle, run.notes)
    assert back.filters_before == run.filters_before
    assert back.filters_during == run.filters_during
    assert (back.receive_all_before, back.receive_all_during) == (1, 1)
    assert back.wall_s == run.wall_s
    key = [(m.arbitration_id, bytes(m.data)) for m in back.frames]
    assert key == [(m.arbitration_id, bytes(m.data)) for m in run.frames]
    # what the test injected stays out of the nodes' frames, as in the guest
    assert [(m.arbitration_id, bytes(m.data)) for m in back.injected] == [
        (m.arbitration_id, bytes(m.data)) for m in run.injected
    ]
    assert len(back.node_frames()) == len(run.node_frames()) == 2
    assert back.marker_index("spoof") == run.marker_index("spoof") == 1


def test_a_run_that_left_no_record_fails_by_name(tmp_path: Path) -> None:
    with pytest.raises(AssertionError, match="no record of the run 'fig9'"):
        NodeRun.load(tmp_path, "fig9")


def test_a_record_of_other_code_or_a_changed_log_is_refused(tmp_path: Path) -> None:
    run = a_run(tmp_path)
    path = run.save(tmp_path)
    record = json.loads(path.read_text())
    del record["gateway"]
    path.write_text(json.dumps(record))
    with pytest.raises(AssertionError, match="not a record of this code's runs"):
        NodeRun.load(tmp_path, "fig10")
    run.save(tmp_path)
    write_log(run.log_path, run.frames[:2])  # the log was written over after the run
    with pytest.raises(AssertionError, match="changed since the run"):
        NodeRun.load(tmp_path, "fig10")
