"""A frame that passes E2E but is not physically believable is not used (issue 9, item 2).

Each case feeds the gateway a healthy input stream until it is ACTIVE, then one input that fails
one plausibility check; the gateway must leave ACTIVE (DEGRADED, or PASSIVE for a speed it is not
certified for; zero, ``active=False``), count the frame, and say why in GatewayStatus (the fault
bit and the mode's reason); a plausible frame brings the input back, and the gateway re-arms.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
    Faults,
    Frame,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import Counter
from gateway.control_law import ControlLaw, LawConfig
from gateway.controller import load_bank
from gateway.node import GatewayNode
from rda_base.units import RAD_PER_DEG
from timing import GATEWAY_PERIOD_S
from timing.clock import FakeClock

CODEC = Codec.default()
BANK = load_bank()


def healthy(k: int, y_la_m: float = 0.3) -> list[Frame]:
    """The inputs of cycle k at their DBC rates (camera every 4th, speed every 2nd cycle)."""
    frames: list[Frame] = [SteeringAngle(0.05 * RAD_PER_DEG)]
    if k % 4 == 0:
        frames.append(CameraLane(y_la_m, 45.0))
    if k % 2 == 0:
        frames.append(VehicleSpeed(25.0))
    frames.append(ActuatorStatus(0.0, ActuatorState.IDLE))
    return frames


def run(fault: Callable[[int, list[Frame]], list[Frame]], cycles: int = 90) -> GatewayNode:
    node = GatewayNode(None, CODEC, ControlLaw(BANK, LawConfig()), FakeClock())
    counters: dict[type[Frame], Counter] = {}
    node.statuses = []  # type: ignore[attr-defined]
    node.corrections = []  # type: ignore[attr-defined]
    node.modes = []  # type: ignore[attr-defined]
    for k in range(cycles):
        t = k * GATEWAY_PERIOD_S
        for frame in fault(k, healthy(k)):
            counter = counters.setdefault(type(frame), Counter())
            node.on_frame(CODEC.encode(frame, counter.next()), t)
        out = node.cycle(t)
        node.modes.append((node.mode, node.reason))  # type: ignore[attr-defined]
        for msg in out:
            decoded = CODEC.decode(msg)
            assert decoded is not None and decoded.crc_ok
            if isinstance(decoded.frame, GatewayStatus):
                node.statuses.append(decoded.frame)  # type: ignore[attr-defined]
            elif isinstance(decoded.frame, GatewayCorrection):
                node.corrections.append(decoded.frame)  # type: ignore[attr-defined]
    return node


def replace_camera(k0: int, make: Callable[[int], CameraLane]) -> Callable[..., list[Frame]]:
    def fault(k: int, frames: list[Frame]) -> list[Frame]:
        if k < k0:
            return frames
        return [make(k) if isinstance(f, CameraLane) else f for f in frames]

    return fault


#: the cycle the fault starts: the gateway is ACTIVE from cycle 31 (camera VALID at its 4th
#: frame, cycle 12, then 20 valid cycles of arming)
K0 = 50


@pytest.mark.parametrize(
    ("name", "fault", "bit", "mode", "reason"),
    [
        ("another camera's look-ahead (30 m, designed for 45 m)",
         replace_camera(K0, lambda k: CameraLane(0.3, 30.0)), Faults.IMPLAUSIBLE,
         GatewayMode.DEGRADED, ModeReason.CAMERA_IMPLAUSIBLE),
        ("y_la jumping a lane width further at every frame",
         replace_camera(K0, lambda k: CameraLane(0.3 + 3.5 * ((k - K0 + 4) // 4), 45.0)),
         Faults.IMPLAUSIBLE, GatewayMode.DEGRADED, ModeReason.CAMERA_IMPLAUSIBLE),
        ("camera quality LOW, below what the DDE needs",
         replace_camera(K0, lambda k: CameraLane(0.3, 45.0, quality=1)), Faults.IMPLAUSIBLE,
         GatewayMode.DEGRADED, ModeReason.CAMERA_IMPLAUSIBLE),
        ("y_la beyond any tracked lane (32 m)",
         replace_camera(K0, lambda k: CameraLane(32.0, 45.0)), Faults.IMPLAUSIBLE,
         GatewayMode.DEGRADED, ModeReason.CAMERA_IMPLAUSIBLE),
        ("a speed outside the certified 15..35 m/s",
         lambda k, fs: [VehicleSpeed(40.0) if isinstance(f, VehicleSpeed) and k >= K0 else f
                        for f in fs], Faults.SPEED_NOT_CERTIFIED,
         GatewayMode.PASSIVE, ModeReason.SPEED_NOT_CERTIFIED),
        ("an actuator applying more than its authority",
         lambda k, fs: [ActuatorStatus(6 * RAD_PER_DEG, ActuatorState.ACTIVE)
                        if isinstance(f, ActuatorStatus) and k >= K0 else f for f in fs],
         Faults.IMPLAUSIBLE, GatewayMode.DEGRADED, ModeReason.ACTUATOR_IMPLAUSIBLE),
    ],
)  # fmt: skip
def test_an_implausible_input_is_not_used(
    name: str,
    fault: Callable[[int, list[Frame]], list[Frame]],
    bit: Faults,
    mode: GatewayMode,
    reason: ModeReason,
) -> None:
    node = run(fault)
    modes = node.modes  # type: ignore[attr-defined]
    assert modes[K0 - 1] == (GatewayMode.ACTIVE, ModeReason.NONE), name
    assert set(modes[K0 + 5 :]) == {(mode, reason)}, name
    before = node.corrections[K0 - 15 : K0]  # type: ignore[attr-defined]
    after = node.corrections[K0 + 5 :]  # type: ignore[attr-defined]
    assert all(c.active and c.delta_correction_rad == 0.0 for c in before)  # a safe driver
    assert all(not c.active and c.delta_correction_rad == 0.0 for c in after), name
    assert any(s.faults & bit for s in node.statuses), name  # type: ignore[attr-defined]
    assert all(not s.faults & bit for s in node.statuses[: K0 // 10]), name  # type: ignore[attr-defined]
    assert node.statuses[-1].reason is reason  # type: ignore[attr-defined]
    counts = node.inputs.counts()
    if bit is Faults.IMPLAUSIBLE:
        assert sum(row["implausible"] for row in counts.values()) > 0


def test_a_plausible_frame_brings_the_input_back() -> None:
    """One jumped camera frame (the first from K0 on); the frames after it are plausible again
    (measured against the last *used* frame), so the input is VALID at the next camera frame
    and the gateway re-arms: DEGRADED for that camera period, STANDBY for arm_cycles, ACTIVE."""
    kj = 4 * -(-K0 // 4)  # the first camera frame from K0 on
    node = run(replace_camera(K0, lambda k: CameraLane(3.8 if k == kj else 0.3, 45.0)), 110)
    modes = [m for m, _ in node.modes]  # type: ignore[attr-defined]
    assert modes[kj - 1] is GatewayMode.ACTIVE
    assert modes[kj : kj + 4] == [GatewayMode.DEGRADED] * 4
    assert modes[kj + 4 : kj + 4 + 19] == [GatewayMode.STANDBY] * 19
    assert set(modes[kj + 4 + 19 :]) == {GatewayMode.ACTIVE}
    assert all(c.active for c in node.corrections[kj + 4 + 19 :])  # type: ignore[attr-defined]
    assert node.inputs.states[CameraLane].implausible == 1
