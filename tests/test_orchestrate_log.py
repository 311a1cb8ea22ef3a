"""The end of a run waits for the logger exactly as long as it must (rda.orchestrate)."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from rda.orchestrate import ProgressListener, _await_logged, _sent


def feed(listener: ProgressListener, frames: int, pause_s: float) -> threading.Thread:
    """A logger thread that receives ``frames`` frames, after ``pause_s``."""

    def run() -> None:
        time.sleep(pause_s)
        for _ in range(frames):
            listener.on_message_received(can.Message(arbitration_id=0x100))

    thread = threading.Thread(target=run)
    thread.start()
    return thread


def test_the_wait_ends_when_the_logger_has_every_frame_sent() -> None:
    listener = ProgressListener(0x500, None)
    thread = feed(listener, 500, 0.2)  # later than any poll: the wait must not give up early
    _await_logged(listener, 500, limit_s=60.0)
    assert listener.frames == 500
    thread.join()


def test_without_a_count_the_bus_must_fall_quiet() -> None:
    listener = ProgressListener(0x500, None)
    thread = feed(listener, 50, 0.0)
    thread.join()
    _await_logged(listener, None)
    assert listener.frames == 50


def test_a_count_never_reached_falls_back_to_quiet() -> None:
    listener = ProgressListener(0x500, None)
    feed(listener, 3, 0.0).join()
    _await_logged(listener, 10, limit_s=0.05)  # three of ten came: wait for quiet, then go
    assert listener.frames == 3


def test_frames_sent_are_summed_over_every_participant() -> None:
    assert _sent({"SimSync": 3, "CameraLane": 2}, {"GatewayCorrection": 4}, {}) == 9
    assert _sent({"SimSync": 3}, None) is None  # a killed gateway wrote no counts


def test_every_in_process_log_names_the_channel_virtual0_and_the_hub_hub0(
    tmp_path: Path,
) -> None:
    """The in-process runs' ``virtual`` channel has an internal name (``rda-run-...``); the
    log names ``virtual0`` instead, whether it is written as frames are sent (the one-thread
    lock step) or by a receiver (a run that kills the gateway: threads). The hub's log names
    ``hub0``. Each line is a received frame, in time order."""
    from rda.commands.run import fault_plan
    from rda.faults import FaultPlan, parse_faults
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan

    plan = NodePlan(scenario="fig10", duration_s=1.0)
    kill = parse_faults(["gateway-kill@0.5-0.6"])
    runs = {
        "one-thread": ("virtual", FaultPlan(), "virtual0"),
        "threads": ("virtual", kill, "virtual0"),
        "hub": ("remote", FaultPlan(), "hub0"),
    }
    for name, (transport, faults, channel) in runs.items():
        log = tmp_path / f"{name}.log"
        with_faults = fault_plan(plan, faults, transport, tmp_path)  # as rda run makes it
        result = run(RunConfig(with_faults, transport, log_path=log, faults=faults))  # type: ignore[arg-type]
        lines = log.read_text().splitlines()
        assert len(lines) == result.frames_logged > 500, name
        fields = [line.split() for line in lines]
        assert {f[1] for f in fields} == {channel}, name
        assert {f[3] for f in fields} == {"R"}, name
        stamps = [float(f[0].strip("()")) for f in fields]
        assert stamps == sorted(stamps), name
