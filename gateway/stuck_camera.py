"""A frozen camera: fresh, intact, plausible frames whose ``y_la`` no longer moves.

E2E sees a camera that repeats its last value as healthy (the alive counter runs, the CRC is
right), and every value check of :mod:`gateway.plausibility` passes, since the value is one the
camera really measured a moment ago. What gives it away is the car: the look-ahead offset
keeps moving as it moved before, and moves more when the steering moves. The gateway knows
both. While consecutive
camera frames carry a bit-identical ``y_la`` (the first of them exposed at ``t1``), this check
predicts where ``y_la`` should be at the latest one's exposure, ``tau`` later::

    y_hat(tau) - y_la(t1) = y'(t1) tau + y_exc(tau)
    y_exc = G_hat (delta(t) - delta(t1)),   from rest at t1                    (20)

``y'(t1)`` is the slope from the last camera sample before the run to its first one; ``delta``
is the total front-wheel angle, the driver's ``delta_d`` (SteeringAngle) plus the applied
correction (ActuatorStatus); ``G_hat`` is the ECU's model of eq. (20) at the measured speed.
The camera is frozen when at least ``frozen_min_frames`` identical frames sit farther than
``frozen_excitation_m`` from that prediction. The prediction leaves out the free motion's
curvature (``y_la''`` is a few m/s^2 on a highway: centimetres over a run of 120 ms) and so
does not need it estimated from the samples, which noise would spoil.

Why it does not fire on a true camera: a true ``y_la`` that stays within one LSB (1 mm) over
several frames is at rest, and so is the slope into the run (within an LSB per frame time, a
few millimetres over the run); the prediction can then only leave the run through ``y_exc``, a
steering change of decimetres' worth that such a car would have shown. The nominal ``G_hat``
moves faster than the true car at first (it has no tyre lag), so the threshold sits well
above the LSB (0.10 m by default), and the paper's claims at all of Table 1's corners (tests)
run with the check on. A noisy camera repeats a value by chance now and then, with a slope
estimate off by about ``sqrt(2) sigma`` per frame time: four frames (the default) make such a
run rare (below 1e-4 for ``sigma`` = 1 cm) and the slope's error small against the threshold.

What it cannot see: a freeze at a moment when ``y_la`` was at rest anyway and the steering
stays put (a car in a steady turn that matches the road's, until the road changes). A camera
with a known noise floor (``camera_noise_floor_m`` > 0) is frozen on repeats alone: the
chance that ``n`` frames of a camera with noise ``sigma`` round to the same 1 mm step is about
``(LSB / (2 sqrt(pi) sigma))^(n - 1)``; the check asks for the ``n`` that makes it below 1e-9.

State (the angle history, the repeat run) lives here; the node time comes in from
:class:`gateway.inputs.GatewayInputs`, which owns this check.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from typing import Final

from dbc.frames import CameraLane
from timing import GATEWAY_PERIOD_S
from vehicle_model.params import VehicleParams
from vehicle_model.reduced import reduced_model

__all__ = ["StuckCameraCheck", "frames_for_noise_floor"]

#: the chance of an innocent run of repeats the noise-floor check accepts
_FALSE_ALARM: Final = 1e-9


def frames_for_noise_floor(noise_m: float, lsb_m: float) -> int:
    """How many identical frames a camera with white noise ``noise_m``, reported in steps of
    ``lsb_m``, makes with a chance below 1e-9 (module docstring); a very large number when the
    noise is 0.

    >>> frames_for_noise_floor(0.01, 0.001)
    7
    """
    if not noise_m > 0.0:
        return 1 << 30
    p_same = min(lsb_m / (2.0 * math.sqrt(math.pi) * noise_m), 0.999)
    return 1 + math.ceil(math.log(_FALSE_ALARM) / math.log(p_same))


class StuckCameraCheck:
    """Is the camera's latest frame one of a run of identical values the car says is wrong?

    Parameters
    ----------
    calibration
        The ECU's nominal car, for ``G_hat`` (the control law's ``LawConfig.calibration``).
    lsb_m
        The resolution of ``y_la`` on the wire (CAM_LaneOffsetLA's DBC factor) [m].
    min_frames
        Identical frames (the first included) before the excitation test may fire.
    excitation_m
        ``|y_exc|`` above which the identical frames cannot be true [m].
    noise_floor_m
        The camera's specified noise; > 0 makes a run of repeats alone a freeze.
    history_s
        How far back the total steering angle is kept [s].
    """

    __slots__ = (
        "_history",
        "_models",
        "_slope",
        "calibration",
        "excitation_m",
        "first_exposure_s",
        "frozen",
        "min_frames",
        "noise_frames",
        "repeats",
    )

    def __init__(
        self,
        calibration: VehicleParams,
        lsb_m: float,
        min_frames: int = 4,
        excitation_m: float = 0.10,
        noise_floor_m: float = 0.0,
        history_s: float = 1.0,
    ) -> None:
        if min_frames < 2:
            raise ValueError(f"expected min_frames >= 2, but got {min_frames}")
        if not (math.isfinite(excitation_m) and excitation_m > 0.0):
            raise ValueError(f"expected excitation_m > 0 and finite, but got {excitation_m!r}")
        self.calibration = calibration
        self.min_frames = min_frames
        self.excitation_m = excitation_m
        self.noise_frames = max(min_frames, frames_for_noise_floor(noise_floor_m, lsb_m))
        #: (node time, total front-wheel angle) once per gateway cycle; NaN when unknown
        cycles = max(2, round(history_s / GATEWAY_PERIOD_S))
        self._history: deque[tuple[float, float]] = deque(maxlen=cycles)
        self._models: dict[float, tuple[float, float]] = {}
        self.repeats = 0  #: identical frames in the current run, the first one included
        self.first_exposure_s = math.nan  #: when the first of them was exposed
        self.frozen = False  #: the current run was found frozen (sticky until the value moves)
        self._slope = 0.0  #: y_la's slope into the current run [m/s]

    def reset(self) -> None:
        self._history.clear()
        self.repeats = 0
        self.first_exposure_s = math.nan
        self.frozen = False

    def record(self, now_s: float, delta_total_rad: float) -> None:
        """Once per gateway cycle: the total front-wheel angle the car has now [rad]."""
        self._history.append((now_s, delta_total_rad))

    def check(
        self,
        frame: CameraLane,
        exposure_s: float,
        previous: CameraLane | None,
        previous_exposure_s: float,
        speed_mps: float,
    ) -> bool:
        """One E2E-good camera frame exposed at ``exposure_s`` (node time), after the last
        frame used (``previous``, exposed at ``previous_exposure_s``): frozen?"""
        if previous is None or frame.y_la_m != previous.y_la_m:
            # a new run starts with this frame; the slope into it, from the last sample
            dt_s = exposure_s - previous_exposure_s
            self._slope = (
                (frame.y_la_m - previous.y_la_m) / dt_s
                if previous is not None and 0.0 < dt_s <= 0.2
                else 0.0
            )
            if not math.isfinite(self._slope):
                self._slope = 0.0
            self.repeats = 1
            self.first_exposure_s = exposure_s
            self.frozen = False
            return False
        self.repeats += 1
        if self.frozen:
            return True
        if self.repeats >= self.noise_frames:
            self.frozen = True
        elif self.repeats >= self.min_frames and math.isfinite(speed_mps) and speed_mps > 1.0:
            tau_s = exposure_s - self.first_exposure_s
            predicted = self._slope * tau_s + self.excitation(
                self.first_exposure_s, exposure_s, speed_mps
            )
            self.frozen = abs(predicted) > self.excitation_m
        return self.frozen

    def excitation(self, t0_s: float, t1_s: float, speed_mps: float) -> float:
        """``y_exc`` at ``t1_s`` of the module docstring: ``G_hat`` from rest at ``t0_s``, driven
        by the change of the recorded angle since ``t0_s`` [m]. 0.0 without a history there;
        NaN angles (an input missing) contribute nothing."""
        b1, b2 = self._ghat(speed_mps)
        history = self._history
        reference = math.nan
        x1 = x2 = 0.0
        n = len(history)
        for k in range(n):
            t_k, delta = history[k]
            t_next = history[k + 1][0] if k + 1 < n else math.inf
            if t_next <= t0_s:
                continue
            if t_k >= t1_s:
                break
            if math.isnan(reference):
                reference = delta
            step = delta - reference
            tau = min(t_next, t1_s) - max(t_k, t0_s)
            if not (tau > 0.0 and math.isfinite(step)):
                continue
            # exact ZOH of A_hat = [[0, u], [0, 0]], B_hat = [b1, b2] over tau      (20)
            x1 += speed_mps * tau * x2 + (b1 * tau + 0.5 * speed_mps * b2 * tau * tau) * step
            x2 += b2 * tau * step
        return x1

    def _ghat(self, speed_mps: float) -> tuple[float, float]:
        key = round(speed_mps, 2)
        cached = self._models.get(key)
        if cached is None:
            # the law's G_hat: eq. (21)'s simplification, no mass term
            model = reduced_model(replace(self.calibration, u=key), keep_mass_term=False)
            cached = (float(model.B[0, 0]), float(model.B[1, 0]))
            if len(self._models) > 512:
                self._models.clear()
            self._models[key] = cached
        return cached
