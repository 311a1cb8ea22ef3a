"""The frozen-camera check (gateway/stuck_camera.py): fresh, intact frames whose y_la stopped.

A check that fires on a healthy car is as bad as one that never fires, so both sides are here:
a car at rest with a steady camera, and a noisy camera repeating a value by chance, are not
frozen; a y_la that stops while its slope or the steering says it moves is. The excitation is
checked against G_hat itself, discretised independently with the matrix exponential. On the
whole loop: tests/test_fault_matrix.py (camera-frozen rows), tests/test_chain_claims.py (no false
alarm at any of the 48 corners).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from dbc.codec import Codec
from dbc.frames import CameraLane
from gateway.inputs import GatewayInputs
from gateway.plausibility import DEFAULT_PLAUSIBILITY, Failures, PlausibilityConfig
from gateway.stuck_camera import StuckCameraCheck, frames_for_noise_floor
from rda_base.units import RAD_PER_DEG
from vehicle_model.discretise import zoh
from vehicle_model.params import NOMINAL
from vehicle_model.reduced import reduced_model

DT = 0.01
CAMERA_DT = 0.04
AGE = 0.08
SPEED = 25.0
#: CAM_LaneOffsetLA's resolution, from the DBC
LSB_M = Codec.default().scale(CameraLane, "CAM_LaneOffsetLA")


def drive(
    check: StuckCameraCheck,
    y_la: list[float],
    delta_rad: float | list[float] = 0.0,
) -> list[bool]:
    """Camera frames ``y_la`` every 40 ms (exposed 80 ms before), the angle every 10 ms."""
    steps = len(y_la) * 4
    deltas = [delta_rad] * steps if isinstance(delta_rad, float) else delta_rad
    out: list[bool] = []
    previous: CameraLane | None = None
    previous_exposure = math.nan
    for k in range(steps):
        t = k * DT
        check.record(t, deltas[k])
        if k % 4 == 0:
            frame = CameraLane(y_la[k // 4], 45.0, age_s=AGE)
            frozen = check.check(frame, t - AGE, previous, previous_exposure, SPEED)
            out.append(frozen)
            if not frozen:  # the node keeps the last frame it used
                previous, previous_exposure = frame, t - AGE
    return out


def test_a_car_at_rest_with_a_steady_camera_is_not_frozen() -> None:
    assert not any(drive(StuckCameraCheck(NOMINAL, LSB_M), [0.3] * 100, 0.05 * RAD_PER_DEG))


def test_a_moving_y_la_that_stops_is_frozen_on_the_fourth_identical_frame() -> None:
    # y_la moving at 1 m/s, then stuck: the slope into the run predicts 0.12 m at 120 ms
    y = [0.04 * k for k in range(10)] + [0.36] * 10
    frozen = drive(StuckCameraCheck(NOMINAL, LSB_M), y)
    first = frozen.index(True)
    assert first == 9 + 3  # the 9th sample starts the run; 4 identical frames
    assert all(frozen[first:])  # sticky while the value stays


def test_a_slow_y_la_that_stops_is_not_frozen() -> None:
    # 0.2 m/s into the run: 0.024 m at 120 ms, 0.07 m at 360 ms: within the threshold
    y = [0.008 * k for k in range(10)] + [0.072] * 10
    assert not any(drive(StuckCameraCheck(NOMINAL, LSB_M), y))


def test_a_steering_step_under_a_stuck_camera_is_frozen_and_matches_g_hat() -> None:
    step_rad = 0.2 * RAD_PER_DEG
    deltas = [0.0] * 20 + [step_rad] * 60
    check = StuckCameraCheck(NOMINAL, LSB_M)
    frozen = drive(check, [0.5] * 20, deltas)
    assert not any(frozen[:5])
    assert any(frozen)
    # the excitation against G_hat's own ZOH: from rest at 0.1 s, the step at 0.2 s, to 0.4 s
    model = reduced_model(replace(NOMINAL, u=SPEED), keep_mass_term=False)
    Ad, Bd = zoh(model.A, model.B, DT)
    x = np.zeros(2)
    for _ in range(20):
        x = Ad @ x + Bd[:, 0] * step_rad
    assert check.excitation(0.1, 0.4, SPEED) == pytest.approx(x[0], rel=1e-9)


def test_a_steering_change_too_small_to_show_is_not_frozen() -> None:
    deltas = [0.0] * 20 + [0.001 * RAD_PER_DEG] * 60  # y_exc ~ 3 mm over the run
    assert not any(drive(StuckCameraCheck(NOMINAL, LSB_M), [0.5] * 20, deltas))


def test_an_unknown_steering_angle_adds_no_excitation() -> None:
    deltas = [math.nan] * 80
    assert not any(drive(StuckCameraCheck(NOMINAL, LSB_M), [0.5] * 20, deltas))


def test_a_known_noise_floor_makes_repeats_alone_a_freeze() -> None:
    n = frames_for_noise_floor(0.01, LSB_M)
    assert n == 7
    frozen = drive(StuckCameraCheck(NOMINAL, LSB_M, noise_floor_m=0.01), [0.3] * 12)
    assert frozen.index(True) == n - 1
    # the chance it rests on: about (LSB / (2 sqrt(pi) sigma))^(n-1) < 1e-9
    assert LSB_M == 0.001
    assert (LSB_M / (2 * math.sqrt(math.pi) * 0.01)) ** (n - 1) < 1e-9


def test_a_noisy_camera_is_rarely_frozen() -> None:
    """sigma = 1 cm on a car moving 0.5 m/s at the look-ahead, 20 000 frames (800 s)."""
    rng = np.random.default_rng(7)
    truth = 0.02 * np.arange(20_000) % 2.0  # a saw tooth, at most 0.5 m/s
    y = list(np.round(truth + 0.01 * rng.standard_normal(truth.size), 3))
    assert sum(drive(StuckCameraCheck(NOMINAL, LSB_M), y)) == 0


def test_the_gateway_refuses_a_frozen_frame_as_implausible() -> None:
    from dbc.codec import ActuatorState, ActuatorStatus, Frame, SteeringAngle, VehicleSpeed
    from dbc.e2e import Counter

    codec = Codec.default()
    inputs = GatewayInputs(codec)
    counters: dict[type, Counter] = {}
    failures: list[Failures] = []
    for k in range(80):
        t = k * DT
        frames: list[Frame] = [SteeringAngle(0.0), ActuatorStatus(0.0, ActuatorState.IDLE)]
        if k % 2 == 0:
            frames.append(VehicleSpeed(SPEED))
        if k % 4 == 0:
            y = 0.04 * min(k // 4, 10)  # 1 m/s, stuck from frame 10 on
            frames.append(CameraLane(y, 45.0, age_s=AGE))
        for f in frames:
            counter = counters.setdefault(type(f), Counter())
            decoded = codec.decode(codec.encode(f, counter.next()))
            assert decoded is not None
            inputs.update(decoded, t)
            if isinstance(f, CameraLane):
                failures.append(inputs.states[CameraLane].last_failures)
        inputs.tick(t)
    assert Failures.FROZEN in failures
    assert failures.index(Failures.FROZEN) == 10 + 3
    assert inputs.camera is not None and inputs.camera.y_la_m == pytest.approx(0.4)


def test_the_configuration_is_checked() -> None:
    with pytest.raises(ValueError, match="frozen_min_frames"):
        PlausibilityConfig(frozen_min_frames=1)
    with pytest.raises(ValueError, match="camera_noise_floor_m"):
        PlausibilityConfig(camera_noise_floor_m=-1.0)
    assert DEFAULT_PLAUSIBILITY.frozen_min_frames == 4
