"""The fault matrix: every fault of ``rda run --inject``, on the in-process bus, in lock step.

Each row of :data:`MATRIX` states what the gateway and actuator do about one fault in the
fig2 scenario (a distracted driver; the gateway is ACTIVE from ~0.3 s and corrects at its
authority, 1.47 deg at 25 m/s), checked against the summary decoded from the run's candump log
(:mod:`rda.fault_report`): the GatewayStatus mode sequence and fault bits, the bound on the
gateway's first reaction, the actuator's state sequence and its TIMEOUT_ZERO, the output bound,
and whether the car stayed on the road. The expectations follow from the gateway's design
(gateway/ecu.py, gateway/modes.py, gateway/limits.py, dbc/e2e_state.py): a lost or implausible
input takes ACTIVE to DEGRADED and the correction fades to zero at the rate limit (never a
jump); when the input is back the gateway re-arms through STANDBY (20 valid cycles) to ACTIVE;
a speed outside 15..35 m/s is PASSIVE; every output stays within the speed-scheduled authority
and rate. The actuator follows the fade and is IDLE once the gateway releases the wheel
(``GWC_Active`` = 0); only a gateway gone silent makes it time out (TIMEOUT_ZERO, 50 ms after
the last command). SecOC drops spoofs and replays.

Every run also checks that nothing is lost: the log holds every frame each node (and the
attacker) says it sent.
"""

from __future__ import annotations

import json
import math
import re
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from dbc.codec import FRAME_TYPES, CameraLane, Codec, GatewayStatus, SteeringAngle, VehicleSpeed
from dbc.secoc import load_key
from gateway.control_law import Method
from gateway.controller import load_bank
from gateway.deadlines import MAX_MISSED, WINDOW_CYCLES
from gateway.inputs import TIMEOUT_CYCLES
from gateway.limits import max_angle_rad, max_rate_rad_s
from gateway.plausibility import DEFAULT_PLAUSIBILITY
from rda.fault_report import CycleLog, fault_summary, read_cycles
from rda.faults import ALL_KINDS, parse_faults
from rda.logs import read_log
from rda.orchestrate import RunConfig, RunResult, run
from rda.replay import ReplayResult, replay
from rda.wiring import NodePlan
from tests.cli_util import assert_usage_error, rda
from timing import GATEWAY_PERIOD_S

CODEC = Codec.default()
BANK = load_bank()
SCENARIO, DURATION_S = "fig2", 3.0
DT = GATEWAY_PERIOD_S

# --- the bounds, named ----------------------------------------------------------------------
#: the authority at fig2's 25 m/s (gateway/limits.py), plus half a GWC_CorrectionAngle LSB [deg]
MAX_DEG = math.degrees(max_angle_rad(25.0)) + 0.0025
#: the rate limit at 25 m/s, plus one LSB (0.005 deg) per period of wire rounding [deg/s]
MAX_RATE_DEG_S = math.degrees(max_rate_rad_s(25.0)) + 0.005 / GATEWAY_PERIOD_S
#: the actuator's command timeout, and one more cycle for ActuatorStatus to report it [s]
ACTUATOR_ZERO_S = 0.05 + 2 * DT


#: a bus monitor sees new fault bits alone in the next cyclic GatewayStatus (10 Hz) [s] ...
STATUS_S = CODEC.cycle_time_s(GatewayStatus)
#: ... and a change of the mode or its reason in a spontaneous one, at most GenMsgDelayTime
#: (20 ms) after the status before [s]
CHANGE_S = CODEC.delay_time_s(GatewayStatus)


def stale_after(frame_type: type) -> float:
    """When a bus monitor sees that the gateway took an input that stopped at START for stale,
    at the latest [s]: TIMEOUT_CYCLES of its cycle time, plus one cycle time for the phase of
    its last frame, plus the spontaneous GatewayStatus's delay."""
    return (TIMEOUT_CYCLES + 1) * CODEC.cycle_time_s(frame_type) + DT + CHANGE_S


def refused_after(frame_type: type) -> float:
    """... that it refused the first bad frame of an input: its cycle time (the phase of the
    first bad frame), plus the spontaneous GatewayStatus's delay [s]."""
    return CODEC.cycle_time_s(frame_type) + CHANGE_S


def frozen_after() -> float:
    """... that it found the camera frozen: the frozen check's run of identical frames (the
    first one the genuine value at START), one more cycle for the phase, plus the
    spontaneous GatewayStatus's delay [s]."""
    return (DEFAULT_PLAUSIBILITY.frozen_min_frames + 1) * CODEC.cycle_time_s(CameraLane) + CHANGE_S


@dataclass(frozen=True)
class Expect:
    """One row: a fault, and what today's system does about it."""

    spec: str
    modes: tuple[str, ...]  #: GatewayStatus modes, from the last status before START
    fault_bits: frozenset[str]  #: exactly the bits GatewayStatus raises in the window
    reaction_s: float | None  #: the gateway reacts within this; None: it must not react
    actuator: tuple[str, ...]  #: ActuatorStatus states over the window and after
    timeout_zero_s: float | None  #: TIMEOUT_ZERO within this of START; None: never
    on_road: bool
    #: every genuine correction and applied angle of the run equals the fault-free run's
    same_as_baseline: bool = False
    max_abs_deg: float = MAX_DEG
    max_rate_deg_s: float = MAX_RATE_DEG_S
    #: the reason code GatewayStatus gives with the mode the gateway left ACTIVE for
    reason: str | None = None


#: fade out, re-arm when the input is back, correct again
DEGRADE = ("ACTIVE", "DEGRADED", "STANDBY", "ACTIVE")
#: the actuator follows the fade, is IDLE (exactly 0.0) once the gateway has released the wheel
#: (GWC_Active 0) and while it re-arms, then follows it again: never a timeout
FADED = ("ACTIVE", "IDLE", "ACTIVE")
#: a gateway gone silent: the actuator times out to zero on its own, IDLE while the restarted
#: gateway arms, then follows it
ZERO = ("ACTIVE", "TIMEOUT_ZERO", "IDLE", "ACTIVE")


STEADY = ("ACTIVE",)
NONE: frozenset[str] = frozenset()
W = "@1.5-2.0"  # the window of most rows

MATRIX: tuple[Expect, ...] = (
    Expect(f"camera-dropout{W}", DEGRADE, frozenset({"CAMERA_TIMEOUT"}),
           stale_after(CameraLane), FADED, None, True, reason="CAMERA_MISSING"),
    # a frozen camera (fresh, intact, plausible frames) is given away by the car: y_la stops
    # while its slope and the steering say it moves (gateway.stuck_camera); while correcting ...
    Expect(f"camera-frozen{W}", DEGRADE, frozenset({"CAMERA_TIMEOUT", "IMPLAUSIBLE"}),
           frozen_after(), FADED, None, True, reason="CAMERA_IMPLAUSIBLE"),
    # ... and while the driver's path still looks safe (the freeze would hide the departure)
    Expect("camera-frozen@0.5-1.0", DEGRADE, frozenset({"CAMERA_TIMEOUT", "IMPLAUSIBLE"}),
           frozen_after(), ("IDLE", "ACTIVE"), None, True, reason="CAMERA_IMPLAUSIBLE"),
    Expect(f"camera-quality{W}:q=0", DEGRADE, frozenset({"CAMERA_TIMEOUT"}),
           refused_after(CameraLane), FADED, None, True, reason="CAMERA_MISSING"),
    Expect(f"crc-burst{W}:id=SteeringAngle", DEGRADE,
           frozenset({"STEERING_TIMEOUT", "E2E_ERROR"}), stale_after(SteeringAngle), FADED, None,
           True, reason="STEERING_MISSING"),
    # one frame refused at the jump (and one at the jump back); the latched speed carries on,
    # and the E2E state machine tolerates it (at most one error in its window of five)
    Expect(f"counter-jump{W}:id=VehicleSpeed,by=5", STEADY, frozenset({"E2E_ERROR"}),
           STATUS_S, STEADY, None, True, same_as_baseline=True),
    # a lane 30 m away is a jump no car makes in 40 ms: refused by plausibility
    Expect(f"out-of-range{W}:id=CameraLane,value=30", DEGRADE,
           frozenset({"CAMERA_TIMEOUT", "IMPLAUSIBLE"}), refused_after(CameraLane), FADED, None,
           True, reason="CAMERA_IMPLAUSIBLE"),
    # a true speed outside the certified 15..35 m/s: PASSIVE, faded out, back when it returns
    Expect(f"out-of-range{W}:id=VehicleSpeed,value=40", ("ACTIVE", "PASSIVE", "STANDBY", "ACTIVE"),
           frozenset({"SPEED_NOT_CERTIFIED"}), refused_after(VehicleSpeed), FADED, None, True,
           reason="SPEED_NOT_CERTIFIED"),
    # the "not available" pattern (-32.768 m) is out of any lane's range: refused
    Expect(f"nan{W}:id=CameraLane", DEGRADE, frozenset({"CAMERA_TIMEOUT", "IMPLAUSIBLE"}),
           refused_after(CameraLane), FADED, None, True, reason="CAMERA_IMPLAUSIBLE"),
    Expect(f"steering-loss{W}", DEGRADE, frozenset({"STEERING_TIMEOUT"}),
           stale_after(SteeringAngle), FADED, None, True, reason="STEERING_MISSING"),
    # the speed unknown: the fade runs at the strictest rate; it ends within the window, and
    # the gateway keeps commanding zero (GWC_Active) until DEGRADED gives way to STANDBY
    Expect(f"speed-loss{W}", DEGRADE, frozenset({"SPEED_TIMEOUT"}), stale_after(VehicleSpeed),
           FADED, None, True, reason="SPEED_MISSING"),
    # the gateway's receive filter keeps a flood out of its input path
    Expect(f"flood{W}:id=0x000,n=20", STEADY, NONE, None, STEADY, None, True,
           same_as_baseline=True),
    Expect(f"flood{W}:id=foreign,n=20", STEADY, NONE, None, STEADY, None, True,
           same_as_baseline=True),
    # SecOC: the actuator applies no forged and no replayed frame
    Expect(f"spoof{W}:angle=3", STEADY, NONE, None, STEADY, None, True, same_as_baseline=True),
    Expect(f"replay{W}:from=1.0", STEADY, NONE, None, STEADY, None, True,
           same_as_baseline=True),
    # killed for good: no more status or answer; the actuator zeroes on its own
    Expect("gateway-kill@2.5", STEADY, NONE, 0.0, ("ACTIVE", "TIMEOUT_ZERO"),
           ACTUATOR_ZERO_S, True),
    # killed and restarted: the new gateway says OFF (no inputs yet) in its hello, then goes
    # INIT (E2E state machines), STANDBY (arming) and ACTIVE; its corrections are accepted
    # because it resumes its SecOC freshness from the file
    Expect("gateway-kill@1.5-2.0", ("ACTIVE", "OFF", "INIT", "STANDBY", "ACTIVE"),
           frozenset({"CAMERA_TIMEOUT", "STEERING_TIMEOUT", "SPEED_TIMEOUT", "ACTUATOR_TIMEOUT"}),
           0.0, ZERO, ACTUATOR_ZERO_S, True),
    # stalled for 50 cycles, then going on: no answer in the window (the actuator times out
    # to zero on its own); then the deadline supervision's FAULT (more than 20 of 100 cycles
    # skipped), which lasts until the stall has left its window (0.8 s, past this row's
    # view). FAULT's fade starts from the wheel the actuator reports, already at zero: the
    # gateway releases it (GWC_Active 0) and does not take it up again. The backlog it reads
    # on resuming (every frame of the stall at once) is no jump for the camera's plausibility
    Expect("gateway-stall@1.5-2.0", ("ACTIVE", "FAULT"), NONE, 0.0,
           ("ACTIVE", "TIMEOUT_ZERO", "IDLE"), ACTUATOR_ZERO_S, True, reason="INTERNAL_FAULT"),
)  # fmt: skip


@dataclass
class Run:
    result: RunResult
    cycles: CycleLog
    log_counts: dict[int, int]
    replayed: ReplayResult  #: the log through rda replay's bit-exact replay


def run_with(specs: list[str], tmp: Path) -> Run:
    faults = parse_faults(specs)
    plan = NodePlan(
        scenario=SCENARIO, duration_s=DURATION_S, inject=faults.sensor_specs,
        gateway_stalls=faults.stalls_s,
        freshness_file=tmp / "freshness" if faults.kill_s is not None else None,
    )  # fmt: skip
    config = RunConfig(plan, "virtual", log_path=tmp / "run.log", faults=faults)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the development key's warning
        result = run(config)
        frames = read_log(config.log_path)
        cycles = read_cycles(frames, CODEC, load_key())
        replayed = replay(frames, CODEC, BANK, Method.PROPOSED)
    counts: dict[int, int] = {}
    for m in frames:
        counts[m.arbitration_id] = counts.get(m.arbitration_id, 0) + 1
    return Run(result, cycles, counts, replayed)


@pytest.fixture(scope="module")
def baseline() -> Iterator[Run]:
    with tempfile.TemporaryDirectory() as tmp:
        yield run_with([], Path(tmp))


def test_every_fault_kind_has_a_row() -> None:
    kinds = {parse_faults([row.spec]).windows[0].kind for row in MATRIX}
    assert kinds | {"gateway-restart"} == set(ALL_KINDS)


def assert_nothing_lost(r: Run) -> None:
    """The log holds every frame each node says it sent (the attacker included)."""
    expected: dict[int, int] = dict(r.result.attacker_sent_ids)
    for stats in (r.result.gateway_stats, r.result.vehicle_stats):
        ids = stats["frame_ids"]
        for name, n in stats["sent"].items():
            expected[ids[name]] = expected.get(ids[name], 0) + n
    assert r.log_counts == expected


@pytest.mark.parametrize("row", MATRIX, ids=[row.spec for row in MATRIX])
def test_fault_matrix(row: Expect, baseline: Run, tmp_path: Path) -> None:
    r = run_with([row.spec], tmp_path)
    [got] = fault_summary(r.cycles, parse_faults([row.spec]).windows)
    gateway, actuator, output = got["gateway"], got["actuator"], got["output"]
    assert tuple(gateway["modes"]) == row.modes
    assert frozenset(gateway["fault_bits"]) == row.fault_bits
    if row.reason is not None:
        assert gateway["modes_with_reasons"][1] == f"{row.modes[1]} ({row.reason})"
    if row.reaction_s is None:
        assert gateway["first_reaction_s"] is None
    else:
        assert gateway["first_reaction_s"] is not None
        assert gateway["first_reaction_s"] <= row.reaction_s + 1e-9
    assert tuple(actuator["states"]) == row.actuator
    if row.timeout_zero_s is None:
        assert actuator["first_timeout_zero_s"] is None
    else:
        assert actuator["first_timeout_zero_s"] is not None
        assert actuator["first_timeout_zero_s"] <= row.timeout_zero_s + 1e-9
    assert output["max_abs_correction_deg"] <= row.max_abs_deg + 1e-9
    assert output["max_rate_deg_s"] <= row.max_rate_deg_s + 1e-6
    assert got["road"]["on_road"] is row.on_road
    if row.same_as_baseline:
        assert r.cycles.answers == baseline.cycles.answers
        assert r.cycles.actuator == baseline.cycles.actuator
    assert_nothing_lost(r)
    # every fault's log replays bit-exactly (an attacker's corrections left out by SecOC)
    assert r.replayed.ok, r.replayed.mismatches[:3]
    assert (r.replayed.foreign > 0) is row.spec.startswith(("spoof", "replay"))
    attack = _attack_stats(row, r)
    if attack:
        secoc = r.result.vehicle_stats["secoc"]
        # every frame the actuator read: genuine ones accepted, the attacker's all dropped
        genuine = r.result.gateway_stats["sent"]["GatewayCorrection"]
        assert secoc["ok"] in (genuine - 1, genuine)  # its last words, if read in time
        assert sum(n for s, n in secoc.items() if s != "ok") == attack


def _attack_stats(row: Expect, r: Run) -> int:
    """How many correction frames the attacker sent (spoof, replay), else 0."""
    if not row.spec.startswith(("spoof", "replay")):
        return 0
    return sum(r.result.attacker_sent.values())


def test_baseline_loses_nothing(baseline: Run) -> None:
    assert_nothing_lost(baseline)
    assert baseline.result.vehicle_stats["sync_timeouts"] == 0


@pytest.mark.parametrize(
    "spec",
    ["camera@1", "camera-dropout@x", "camera-dropout@2-1", "crc-burst@1:id=Foo",
     "gateway-restart@3", "flood@1-2:n=0", "spoof@1-2:angle=nan", "counter-jump@1:by=16",
     "gateway-stall@3"],
)  # fmt: skip
def test_bad_specs_are_one_line_usage_errors(spec: str) -> None:
    from rda_base.errors import FaultSpecError, UsageError

    with pytest.raises(FaultSpecError) as info:
        parse_faults([spec])
    assert isinstance(info.value, UsageError) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("specs", "needle"),
    [
        (["gateway-stall@2-3", "gateway-stall@2.5-4"], "do not overlap"),
        (["gateway-kill@2-3", "gateway-stall@2.5-4"], "overlaps its kill"),
        (["gateway-kill@2", "gateway-stall@5-6"], "overlaps its kill"),
    ],
)
def test_stalls_that_overlap_are_one_line_usage_errors(specs: list[str], needle: str) -> None:
    from rda_base.errors import FaultSpecError

    with pytest.raises(FaultSpecError, match=needle):
        parse_faults(specs)


def test_a_stall_is_told_to_both_nodes_and_a_kill_after_it_is_fine() -> None:
    plan = parse_faults(["gateway-stall@1-1.3", "gateway-kill@2-3", "gateway-stall@3-3.2"])
    assert plan.stalls_s == ((1.0, 1.3), (3.0, 3.2))
    assert plan.kill_s == 2.0 and plan.restart_s == 3.0


def test_cli_rejects_a_bad_spec_in_one_line() -> None:
    proc = rda("run", "--transport", "virtual", "--inject", "camera-dropout@5-4")
    assert_usage_error(proc, "expected END > START")


def test_cli_faults_over_the_remote_hub(tmp_path: Path) -> None:
    """Two processes: the car's fault in the vehicle child, the attacker in the orchestrator,
    the gateway SIGKILLed and respawned with its freshness file."""
    out = tmp_path / "s.json"
    proc = rda(
        "run", "--transport", "remote", "--scenario", SCENARIO, "--duration", "3", "--quiet",
        "--log", str(tmp_path / "r.log"), "--summary-json", str(out),
        "--inject", "camera-dropout@1.0-1.3", "--inject", "spoof@1.5-1.8",
        "--inject", "gateway-kill@2.0", "--inject", "gateway-restart@2.3",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.read_text())
    rows = {r["kind"]: r for r in summary["faults"]}
    assert rows["camera-dropout"]["gateway"]["modes"][-3:] == ["DEGRADED", "STANDBY", "ACTIVE"]
    assert "faults injected:" in proc.stdout
    assert summary["attacker_sent"] == {"spoof@1.5-1.8": 30}
    assert (
        summary["actuator_secoc"].get("auth_failed", 0)
        + summary["actuator_secoc"].get("replayed", 0)
        == 30
    )
    kill = rows["gateway-kill"]
    assert kill["end_s"] == 2.3 and kill["actuator"]["first_timeout_zero_s"] <= ACTUATOR_ZERO_S
    # the restarted process answers once its Python is up; its frames are accepted (SecOC)
    assert rows["gateway-restart"]["actuator"]["states"][-1] == "ACTIVE"


# --- several faults in one run, the same expectations ----------------------------------------

#: fig9 (the gateway corrects from ~4 s), run on to 26 s, with every fault of the car's sensors
#: in turn, 2 s apart (each window followed by the gateway's recovery, and the car by its
#: correction), and last a stall of the gateway (its deadline supervision's FAULT and restart);
#: tests/hil/test_hil_faults.py runs the same on vcan0 with the two nodes as processes. The
#: frozen camera comes first, while y_la still moves (at ~1.8 m/s): the check of
#: gateway/stuck_camera.py needs motion to see it. The attacks, the flood and the gateway's
#: kill and restart are the can-utils tests of tests/hil/test_hil_nodes.py on vcan0.
SEQUENCE_FAULTS = (
    "camera-frozen@4.0-4.3",
    "camera-dropout@6.0-6.3",
    "camera-quality@8.0-8.3:q=0",
    "out-of-range@10.0-10.3:id=VehicleSpeed,value=40",
    "crc-burst@12.0-12.3:id=SteeringAngle",
    "out-of-range@14.0-14.3:id=CameraLane,value=30",
    "nan@16.0-16.3:id=CameraLane",
    "steering-loss@18.0-18.3",
    "speed-loss@20.0-20.3",
    "counter-jump@22.0-22.3:id=VehicleSpeed,by=5",
    "gateway-stall@24.0-24.3",
)
SEQUENCE_ARGS = (
    "--scenario", "fig9", "--duration", "26", "--quiet",
    *(arg for spec in SEQUENCE_FAULTS for arg in ("--inject", spec)),
)  # fmt: skip


def test_the_sequence_covers_every_fault_of_the_car_and_a_gateway_stall() -> None:
    from vehicle_sim.faults import SENSOR_KINDS

    kinds = {parse_faults([spec]).windows[0].kind for spec in SEQUENCE_FAULTS}
    assert kinds == {*SENSOR_KINDS, "gateway-stall"}


def _row_for(spec: str) -> Expect:
    """The matrix's row for the same fault, whatever its window."""
    rows = {re.sub(r"@[0-9.\-]+", "", r.spec): r for r in MATRIX}
    return rows[re.sub(r"@[0-9.\-]+", "", spec)]


def check_sequence_run(summary: dict[str, Any]) -> None:
    """Each fault as its matrix row (modes, bits, reaction, output bound, road), and the log
    holding every frame each node says it sent."""
    for spec in SEQUENCE_FAULTS:
        row = _row_for(spec)
        [got] = [r for r in summary["faults"] if r["fault"] == spec]
        gateway, output = got["gateway"], got["output"]
        assert tuple(gateway["modes"]) == row.modes, spec
        assert frozenset(gateway["fault_bits"]) == row.fault_bits, spec
        if row.reason is not None:
            assert gateway["modes_with_reasons"][1] == f"{row.modes[1]} ({row.reason})", spec
        assert row.reaction_s is not None and gateway["first_reaction_s"] is not None
        assert gateway["first_reaction_s"] <= row.reaction_s + 1e-9, spec
        assert output["max_abs_correction_deg"] <= MAX_DEG + 1e-9, spec
        assert output["max_rate_deg_s"] <= MAX_RATE_DEG_S + 1e-6, spec
        assert got["road"]["on_road"] is row.on_road, spec
    # the stall's 30 cycles skipped, and its FAULT until no more than 20 of them are left in
    # the supervision's window of 100 cycles: 80 cycles after it
    deadlines = summary["gateway_deadlines"]
    assert (deadlines["max_missed"], deadlines["window_cycles"]) == (MAX_MISSED, WINDOW_CYCLES)
    assert deadlines["stalled_cycles"] == 30
    assert deadlines["fault_cycles"] == WINDOW_CYCLES - MAX_MISSED
    counts = summary["frames_per_id"]
    sent = {**summary["gateway_sent"], **summary["vehicle_sent"]}
    for name, n in sent.items():
        frame_type = next(t for t in FRAME_TYPES if t.__name__ == name)
        assert counts[f"0x{CODEC.frame_id(frame_type):03X} {name}"] == n, name
    assert summary["departed"] is False


def test_every_fault_of_the_car_in_one_run_in_process(tmp_path: Path) -> None:
    out = tmp_path / "s.json"
    proc = rda("run", *SEQUENCE_ARGS, "--transport", "virtual", "--summary-json", str(out))
    assert proc.returncode == 0, proc.stderr
    check_sequence_run(json.loads(out.read_text()))
