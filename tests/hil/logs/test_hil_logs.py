"""The HIL runs' logs checked on the host, after the VM: rates, E2E, completeness, summaries.

These checks need nothing but what a run left in the tier's out folder: its candump log and
its record (``tests/hil/node_runs.py``: the nodes' own stats, what the test injected). They
used to run in the guest, where decoding a whole log again for each of them cost 3-7 s of the
emulated CPUs the runs share; ``rda hil`` now runs them here once the guest's tests are done
(``tools.hil.cli``), on the same files. A run whose record is missing fails its checks.

Outside ``rda hil`` (``RDA_HIL_ARTEFACTS`` unset) they skip: there is nothing to check.
"""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

import can
import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

from dbc.codec import GatewayStatus, SimSync
from rda.logs import log_summary
from tests.hil.helpers import MARKER_ID
from tests.hil.node_runs import (
    CODEC,
    DT_S,
    GATEWAY_SENDS,
    ID,
    STEPS,
    VEHICLE_SENDS,
    NodeRun,
)

RUN_TIMEOUT_S = 300.0  # bounds a hang only


@pytest.fixture(scope="module", params=["fig10", "fig9"])
def clean_run(request: pytest.FixtureRequest, artefacts: Path) -> NodeRun:
    """The clean runs of ``tests/hil/test_hil_nodes.py``, from their artefacts."""
    return NodeRun.load(artefacts, request.param)


def counts_per_window(frames: Sequence[can.Message], window: int) -> list[Counter[int]]:
    """Frames per ID in each run of ``window`` cycles: from just after SimSync(w*j) up to and
    including SimSync(w*(j+1)) (the vehicle's frames of those cycles, the gateway's answers
    to SimSync(w*j) .. SimSync(w*(j+1)-1))."""
    syncs = [i for i, m in enumerate(frames) if m.arbitration_id == ID[SimSync]]
    out = []
    for start in range(0, len(syncs) - window, window):
        lo, hi = syncs[start], syncs[start + window]
        out.append(Counter(m.arbitration_id for m in frames[lo + 1 : hi + 1]))
    return out


def test_frame_rates_per_simulated_cycle_match_the_dbc(clean_run: NodeRun) -> None:
    """Frames per ID per 100 lock-step cycles (1 s of simulated time), counted between SimSync
    frames in the candump log.

    Expected: GenMsgCycleTime / 10 ms frames per 100 cycles for every cyclic ID: 100
    SteeringAngle, ActuatorStatus, SimTruth, SimSync and GatewayCorrection, 50 VehicleSpeed, 25
    CameraLane (the camera's 25 Hz). GatewayStatus (CyclicAndSpontanWithDelay): one in every
    10th cycle, and in between only on a change of the mode or its reason, at least 2 cycles
    (GenMsgDelayTime) after the status before. Tolerance 0: in lock step the rate is fixed per
    cycle, and the wall-clock rate of a slow guest means nothing.
    """
    frames = clean_run.node_frames()
    windows = counts_per_window(frames, 100)
    assert len(windows) == STEPS // 100 - 1  # the last window has no closing SimSync(1500)
    for frame_type in (*VEHICLE_SENDS, *GATEWAY_SENDS):
        if frame_type is GatewayStatus:
            continue
        expected = round(100 * DT_S / CODEC.cycle_time_s(frame_type))
        got = [w[ID[frame_type]] for w in windows]
        assert got == [expected] * len(windows), f"{frame_type.__name__} per 100 cycles: {got}"
    statuses = statuses_by_cycle(frames)
    last_cycle = 100 * len(windows)
    in_runs = [(k, s) for k, s in statuses if k < last_cycle]
    cyclic = [k for k, _ in in_runs if k % 10 == 0]
    assert cyclic == list(range(0, last_cycle, 10))
    for (k0, s0), (k1, s1) in itertools.pairwise(in_runs):
        if k1 % 10:
            assert k1 - k0 >= 2 and (s1.mode, s1.reason) != (s0.mode, s0.reason), (k0, k1)


def statuses_by_cycle(frames: Sequence[can.Message]) -> list[tuple[int, GatewayStatus]]:
    """Each GatewayStatus with its cycle: that of the SimSync before it (the gateway sends a
    cycle's status right before the correction that answers the sync, and the car's next
    SimSync only after that answer). The hellos before the first SimSync are left out."""
    out: list[tuple[int, GatewayStatus]] = []
    sync: int | None = None
    for m in frames:
        if m.arbitration_id not in (ID[SimSync], ID[GatewayStatus]):
            continue
        decoded = CODEC.decode(m)
        assert decoded is not None and decoded.ok
        frame = decoded.frame
        if isinstance(frame, SimSync):
            sync = frame.cycle
        elif isinstance(frame, GatewayStatus) and sync is not None:
            out.append((sync, frame))
    return out


def test_every_frame_in_the_log_passes_e2e(clean_run: NodeRun) -> None:
    """Every frame in the log passes an AUTOSAR E2E profile 2 check written here apart from the
    project's E2E code: DLC 8; CRC byte 0 equal to cantools' ``compute_profile2_crc`` with the
    Data ID the DBC's E2EDataIDList gives for the frame's counter; and each ID's alive counter
    (low nibble of byte 1) stepping by exactly 1 mod 16 from its first frame to its last, the
    gateway's hello and shutdown frames included; and every frame decodes to defined values.
    Expected: no failure of any kind, for all eight IDs, and no frame of an ID outside the
    DBC except the test's own barrier markers."""
    foreign = {m.arbitration_id for m in clean_run.frames if CODEC.frame_type(m.arbitration_id)
               is None}  # fmt: skip
    assert foreign <= {MARKER_ID}
    last: dict[int, int] = {}
    failures: Counter[tuple[str, str]] = Counter()
    checked: Counter[str] = Counter()
    for m in clean_run.node_frames():
        frame_type = CODEC.frame_type(m.arbitration_id)
        assert frame_type is not None
        name, data = frame_type.__name__, bytes(m.data)
        checked[name] += 1
        if len(data) != 8:
            failures[name, "dlc"] += 1
            continue
        counter = data[1] & 0x0F
        data_id = CODEC.data_ids(frame_type)[counter]
        covered = data[:4] if CODEC.secured(frame_type) else data  # SecOC: the authentic PDU
        if compute_profile2_crc(covered, data_id) != data[0]:
            failures[name, "crc"] += 1
        previous = last.get(m.arbitration_id)
        if previous is not None and counter != (previous + 1) % 16:
            failures[name, f"counter {previous} -> {counter}"] += 1
        last[m.arbitration_id] = counter
        decoded = CODEC.decode(m)
        if decoded is None or decoded.frame is None:
            failures[name, "values"] += 1
    assert not failures, f"E2E failures in {clean_run.log_path}: {dict(failures)}"
    assert set(checked) == {t.__name__ for t in ID}, checked


def test_the_log_holds_every_frame_the_nodes_sent(clean_run: NodeRun) -> None:
    """candump's log against the nodes' own --stats-json: per frame type, as many frames in
    the log as the node says it sent. Expected: equal for all eight IDs (nothing lost between
    the processes, the kernel and candump), and no send errors."""
    logged = Counter(m.arbitration_id for m in clean_run.frames)
    for node, types in ((clean_run.vehicle, VEHICLE_SENDS), (clean_run.gateway, GATEWAY_SENDS)):
        assert node["send_errors"] == 0
        for frame_type in types:
            sent = node["sent"][frame_type.__name__]
            assert logged[ID[frame_type]] == sent, f"{frame_type.__name__}: sent {sent}"


@pytest.mark.parametrize("name", ["fig10", "fig9", "fig9-restart"])
def test_log_summaries_of_the_runs(name: str, artefacts: Path) -> None:
    """The log summaries (``rda report``'s, decoded from each candump log) agree with the
    runs' own checks in the guest: stayed on the road, no correction before the first unsafe
    instant. Kept in ``OUT/plots``, beside the Fig. 10-style plots of these logs
    (``tools.hil.cli.plot_logs``)."""
    plots = artefacts / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    run = NodeRun.load(artefacts, name)
    _, summary = log_summary(run.log_path)
    (plots / f"{run.name}-summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    assert not summary["departed"]
    assert summary["correction_before_first_unsafe_rad"] == 0.0


#: every lock-step log of the tier, what the replay must say of it beyond "bit-exact"
REPLAYED_ON_THE_HOST = {
    "fig9": (),
    "fig10": (),
    # garbage on the gateway's inputs, a counter jump, spoofed corrections (SecOC drops them)
    "fig10-injected": ("GatewayCorrection frames not the gateway's",),
    # the gateway SIGKILLed while it corrects and started again
    "fig9-restart": (),
    # canplayer replays fig10's recorded corrections during another drive
    "gentle-weave-replayed": ("GatewayCorrection frames not the gateway's",),
    # rda run --inject: every fault of the car, and a gateway stall
    "rda-run-faults": (),
    # the main job, rda run --transport auto (tests/hil/test_hil_run.py: fig9 for 6 s)
    "rda-run-fig9": (),
}


@pytest.mark.parametrize("name", sorted(REPLAYED_ON_THE_HOST))
def test_every_lock_step_log_of_the_tier_replays_bit_exactly(name: str, artefacts: Path) -> None:
    """Each log recorded on vcan0, with the nodes as processes, replayed with ``rda replay``:
    the attacks' corrections left out by SecOC, the killed gateway's silence and the restart
    read from the log. Expected: exit 0, "bit-exact", and what the replay says it found."""
    log = artefacts / "candump" / f"{name}.log"
    assert log.is_file(), f"no {log}: its run did not run, or failed, in the guest"
    out = subprocess.run(
        [sys.executable, "-m", "rda.cli", "replay", str(log)],
        capture_output=True, text=True, timeout=RUN_TIMEOUT_S,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    assert "bit-exact" in out.stdout
    for needle in REPLAYED_ON_THE_HOST[name]:
        assert needle in out.stdout, out.stdout[-2000:]
