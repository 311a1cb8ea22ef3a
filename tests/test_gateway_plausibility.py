"""A frame that passes E2E but is not physically believable is not used (issue 9, item 2).

Each case feeds the gateway a healthy input stream for a while, then one input that fails one
plausibility check; the gateway must stop correcting (DEGRADED, zero, ``active=False``),
count the frame, and say why in GatewayStatus; a plausible frame brings the input back.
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


def run(fault: Callable[[int, list[Frame]], list[Frame]], cycles: int = 60) -> GatewayNode:
    node = GatewayNode(None, CODEC, ControlLaw(BANK, LawConfig()), FakeClock())
    counters: dict[type[Frame], Counter] = {}
    node.statuses = []  # type: ignore[attr-defined]
    node.corrections = []  # type: ignore[attr-defined]
    for k in range(cycles):
        t = k * GATEWAY_PERIOD_S
        for frame in fault(k, healthy(k)):
            counter = counters.setdefault(type(frame), Counter())
            node.on_frame(CODEC.encode(frame, counter.next()), t)
        for msg in node.cycle(t):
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


@pytest.mark.parametrize(
    ("name", "fault", "bit"),
    [
        ("another camera's look-ahead (30 m, designed for 45 m)",
         replace_camera(20, lambda k: CameraLane(0.3, 30.0)), Faults.IMPLAUSIBLE),
        ("y_la jumping a lane width further at every frame",
         replace_camera(20, lambda k: CameraLane(0.3 + 3.5 * ((k - 16) // 4), 45.0)),
         Faults.IMPLAUSIBLE),
        ("camera quality LOW, below what the DDE needs",
         replace_camera(20, lambda k: CameraLane(0.3, 45.0, quality=1)), Faults.IMPLAUSIBLE),
        ("y_la beyond any tracked lane (32 m)",
         replace_camera(20, lambda k: CameraLane(32.0, 45.0)), Faults.IMPLAUSIBLE),
        ("a speed outside the certified 15..35 m/s",
         lambda k, fs: [VehicleSpeed(40.0) if isinstance(f, VehicleSpeed) and k >= 20 else f
                        for f in fs], Faults.SPEED_NOT_CERTIFIED),
        ("an actuator applying more than its authority",
         lambda k, fs: [ActuatorStatus(6 * RAD_PER_DEG, ActuatorState.ACTIVE)
                        if isinstance(f, ActuatorStatus) and k >= 20 else f for f in fs],
         Faults.IMPLAUSIBLE),
    ],
)  # fmt: skip
def test_an_implausible_input_is_not_used(
    name: str, fault: Callable[[int, list[Frame]], list[Frame]], bit: Faults
) -> None:
    node = run(fault)
    assert node.mode_cycles[GatewayMode.DEGRADED] > 0, name
    before = node.corrections[:20]  # type: ignore[attr-defined]
    after = node.corrections[25:]  # type: ignore[attr-defined]
    assert all(c.active for c in before)
    assert all(not c.active and c.delta_correction_rad == 0.0 for c in after), name
    assert any(s.faults & bit for s in node.statuses), name  # type: ignore[attr-defined]
    assert all(not s.faults & bit for s in node.statuses[:2]), name  # type: ignore[attr-defined]
    counts = node.inputs.counts()
    if bit is Faults.IMPLAUSIBLE:
        assert sum(row["implausible"] for row in counts.values()) > 0


def test_a_plausible_frame_brings_the_input_back() -> None:
    """One jumped camera frame at cycle 20; the frames after it are plausible again (measured
    against the last *used* frame), so the gateway is back to STANDBY within a camera period
    plus the law's one cycle."""
    node = run(replace_camera(20, lambda k: CameraLane(3.8 if k == 20 else 0.3, 45.0)))
    modes_after = node.corrections[25:]  # type: ignore[attr-defined]
    assert all(c.active for c in modes_after)
    assert node.inputs.states[CameraLane].implausible == 1
