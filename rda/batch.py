"""The offline closed loop for N vehicles at once: :class:`vehicle_sim.batch.BatchVehicles`
and the gateway's own :class:`gateway.control_law.ControlLaw` with ``n=N``, its mode machine
(:class:`gateway.modes.BatchModeMachine`, the same transition table) and its limits.

This is :func:`rda.simulation.simulate` vectorised, period for period in the same order
(measure, law, mode machine and limits, actuator, plant), so vehicle ``i`` of a batch is a single
``rda simulate`` run with ``cases[i]`` to floating-point rounding, modes included
(tests/test_batch.py). The summary metrics are those of :func:`rda.trace.summarize`, reduced as
the run goes so no trace need be kept.

The batch models a *fault-free bus*: every frame arrives on time with its E2E check passed.
The gateway's inputs then follow from the frame schedule alone, and :class:`FaultFreeInputs`
computes them without a latch per vehicle: an input's E2E state machine (:mod:`dbc.e2e_state`)
is VALID from its ``1 + MinOkStateInit``-th reception on (the first one leaves NODATA), nothing
times out, and the plausibility checks of :mod:`gateway.plausibility` that depend on the car,
not on the moment (the camera's look-ahead, the speed's range), are made once per vehicle. The
one check a fault-free run can fail is the camera's range: a car far off the road (|y_la| beyond
``max_abs_y_la_m``) has no lane in view, and the gateway leaves ACTIVE on it; that is checked per
camera frame. (The y_la jump bound holds for any motion the car can make, so a fault-free
camera never fails it.) Faults are what the single run and the bus are for (``rda run
--inject``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dbc.e2e_state import DEFAULT_SM_CONFIG
from dbc.frames import (
    RELEASE_RAD,
    ActuatorStatus,
    CameraLane,
    Frame,
    SteeringAngle,
    VehicleSpeed,
)
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank, load_bank
from gateway.modes import (
    DEFAULT_MODE_CONFIG,
    BatchModeInputs,
    BatchModeMachine,
    Mode,
    ModeConfig,
)
from gateway.plausibility import DEFAULT_PLAUSIBILITY, InputStatus, check_camera, check_speed
from rda.simulation import packaged_codec, trace_from_columns
from rda.trace import Trace
from vehicle_model.highway import HIGHWAY
from vehicle_sim.batch import BatchVehicles, VehicleCase
from vehicle_sim.plant import Y_CG, Y_LA
from vehicle_sim.publisher import CAMERA_QUALITY, publish_periods
from vehicle_sim.scenarios import Scenario
from vehicle_sim.simulator import PLANT_DT_S

FloatArray = NDArray[np.float64]
BLOCK_PERIODS = 50  #: periods whose driver input is formed at once (0.5 s at 100 Hz)

#: the per-vehicle metrics of :func:`rda.trace.summarize` a batch reports (NaN for "never")
METRICS = (
    "departed",
    "max_abs_y_cg_m",
    "max_abs_y_la_m",
    "max_abs_correction_rad",
    "max_abs_request_rad",
    "correction_before_first_unsafe_rad",
    "first_unsafe_s",
    "residual_correction_rad",
    "intervention_time_s",
    "first_intervention_s",
)


IntArray = NDArray[np.int64]


class FaultFreeInputs:
    """The gateway's input statuses for N vehicles on a fault-free bus (module docstring)."""

    def __init__(self, cases: Sequence[VehicleCase], dt_s: float) -> None:
        n = len(cases)
        self.every = publish_periods(packaged_codec(), dt_s)
        self.need = 1 + DEFAULT_SM_CONFIG.min_ok_state_init
        self.received: dict[type[Frame], IntArray] = {
            t: np.zeros(n, dtype=np.int64)
            for t in (CameraLane, VehicleSpeed, SteeringAngle, ActuatorStatus)
        }
        camera_ok = [
            check_camera(CameraLane(0.0, c.params.x_la, CAMERA_QUALITY, True, 0.0)).usable()
            for c in cases
        ]
        speed_ok = [check_speed(VehicleSpeed(c.params.u, True)).usable() for c in cases]
        implausible = int(InputStatus.IMPLAUSIBLE)
        self._static = {
            CameraLane: np.where(camera_ok, 0, implausible),
            VehicleSpeed: np.where(speed_ok, 0, implausible),
        }
        self.speed_mps = np.array([c.params.u for c in cases], dtype=float)
        self._missing = int(InputStatus.MISSING)
        self._camera_out = np.zeros(n, dtype=bool)  #: the last camera frame failed its range
        self._max_abs_y_la_m = DEFAULT_PLAUSIBILITY.max_abs_y_la_m

    def receive(self, k: int, camera_new: NDArray[np.bool_], y_camera_m: FloatArray) -> None:
        """Count period ``k``'s receptions; ``y_camera_m`` is the camera's published value."""
        self.received[CameraLane] += camera_new
        with np.errstate(invalid="ignore"):
            out = ~(np.abs(y_camera_m) <= self._max_abs_y_la_m)  # NaN fails too
        np.copyto(self._camera_out, out, where=camera_new)
        for frame_type in (VehicleSpeed, SteeringAngle, ActuatorStatus):
            if k % self.every[frame_type] == 0:
                self.received[frame_type] += 1

    def status(self, frame_type: type[Frame]) -> IntArray:
        """InputStatus codes of one input, now."""
        status = np.where(self.received[frame_type] >= self.need, 0, self._missing)
        static = self._static.get(frame_type)
        if frame_type is CameraLane:
            implausible = int(InputStatus.IMPLAUSIBLE)
            static = np.where(self._camera_out, implausible, self._static[CameraLane])
        if static is not None:
            status = np.where((status == 0) & (static != 0), static, status)
        return status


@dataclass
class BatchResult:
    scenario: Scenario
    method: Method
    cases: Sequence[VehicleCase]
    metrics: dict[str, FloatArray]  #: one value per vehicle; ``departed`` as 0/1
    traces: list[Trace] | None = None

    def summary(self, i: int) -> dict[str, float | bool | None]:
        """Vehicle ``i``'s metrics in :func:`rda.trace.summarize`'s form."""
        out: dict[str, float | bool | None] = {}
        for name in METRICS:
            v = float(self.metrics[name][i])
            out[name] = bool(v) if name == "departed" else (None if np.isnan(v) else v)
        return out


def simulate_batch(
    scenario: Scenario,
    cases: Sequence[VehicleCase],
    method: Method | str = Method.PROPOSED,
    bank: ControllerBank | None = None,
    duration_s: float | None = None,
    plant_dt_s: float = PLANT_DT_S,
    y_L_m: float = HIGHWAY.safe_limit_m,
    road_border_m: float = HIGHWAY.road_border_m,
    keep_traces: bool = False,
    mode_config: ModeConfig = DEFAULT_MODE_CONFIG,
) -> BatchResult:
    """Simulate ``scenario`` in closed loop for every vehicle of ``cases`` (linear plant).

    Parameters
    ----------
    scenario
        The base scenario; each case scales its driver (:class:`VehicleCase`).
    cases
        True parameters, sensor chain and driver variation of each vehicle.
    method, bank, duration_s, plant_dt_s, y_L_m, road_border_m
        As :func:`rda.simulation.simulate`.
    keep_traces
        Also return each vehicle's :class:`rda.trace.Trace` (for tests and small batches).
    """
    bank = bank or load_bank()
    method = Method(method)
    dt = bank.dt_s
    duration = scenario.duration_s if duration_s is None else duration_s
    steps = int(np.floor(duration / dt + 1e-9))
    n = len(cases)
    cars = BatchVehicles(scenario, cases, dt, steps, plant_dt_s)
    law = ControlLaw(bank, LawConfig(method=method, y_L_m=y_L_m), n=n)
    machine = BatchModeMachine(n, mode_config)
    inputs = FaultFreeInputs(cases, dt)
    enabled, no_fault = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    speed = cars.speed_mps
    t_all = np.array([k * dt for k in range(steps)])
    nan = np.full(n, np.nan)
    max_y_la, max_dc, before = np.zeros(n), np.zeros(n), np.zeros(n)
    max_request = np.zeros(n)  #: what the law asked for, before the limits
    unsafe_at, first_act, acting = nan.copy(), nan.copy(), np.zeros(n)
    dc = np.zeros(n)
    rows: dict[str, FloatArray] | None = None
    if keep_traces:
        names = (
            "dd", "dc", "ycg", "yla", "est", "true", "ycg_true", "applied", "cam", "mode",
            "request", "active",
        )  # fmt: skip
        rows = {k: np.full((steps, n), np.nan) for k in names}
    for k0 in range(0, steps, BLOCK_PERIODS):
        K = min(BLOCK_PERIODS, steps - k0)
        cars.begin_block(k0, K)
        blk_dc, blk_yla, blk_true = np.empty((K, n)), np.empty((K, n)), np.empty((K, n))
        for i in range(K):
            dd, y_cam, age, applied = cars.measure()
            applied_prev = applied.copy()
            k = k0 + i
            inputs.receive(k, cars.camera.new, y_cam)
            status = [inputs.status(t) for t in (CameraLane, VehicleSpeed, SteeringAngle)]
            status.append(inputs.status(ActuatorStatus))
            # the law runs where the gateway is ACTIVE with every input usable (gateway/ecu.py)
            ran = machine.mode == int(Mode.ACTIVE)
            for s_ in status:
                ran &= s_ == 0
            est_before = law.y_la_desired_est_m.copy()
            request = law.step(y_cam, dd, applied_prev, speed, age)
            assert not isinstance(request, float)
            request = np.where(ran, request, 0.0)
            np.fmax(max_request, np.abs(request), out=max_request)
            out, active, reset_law, _ = machine.step(
                BatchModeInputs(
                    enabled=enabled,
                    camera=status[0],
                    speed=status[1],
                    steering=status[2],
                    actuator=status[3],
                    speed_mps=inputs.speed_mps,
                    command_rad=request,
                    internal_fault=no_fault,
                )
            )
            idle = ~ran & ~reset_law
            law.reset(reset_law | idle)  # where no law ran, its states are at rest ...
            np.copyto(law.y_la_desired_est_m, est_before, where=idle)  # ... its estimate kept
            # anti-windup where the law ran and the output is not its request
            law.limit_to(np.where(ran, out, law.delta_C_rad))
            blk_dc[i], blk_yla[i], blk_true[i] = out, cars.x[Y_LA], cars.shadow[Y_LA]
            if rows is not None:
                for name, v in (
                    ("dd", dd), ("dc", out), ("ycg", cars.x[Y_CG]), ("yla", cars.x[Y_LA]),
                    ("est", law.y_la_desired_est_m), ("true", cars.shadow[Y_LA]),
                    ("ycg_true", cars.shadow[Y_CG]), ("applied", applied_prev), ("cam", y_cam),
                    ("mode", machine.mode), ("request", request), ("active", active),
                ):  # fmt: skip
                    rows[name][k] = v
            # GWC_Active = 0 releases the wheel: a command of zero (vehicle_sim.node)
            cars.advance(np.where(active, out, RELEASE_RAD))
        cars.end_block()
        # summarize()'s reductions over the block's rows, per vehicle
        t = t_all[k0 : k0 + K]
        np.abs(blk_dc, out=blk_dc)
        np.maximum(max_y_la, np.abs(blk_yla).max(axis=0), out=max_y_la)
        np.maximum(max_dc, blk_dc.max(axis=0), out=max_dc)
        on = blk_dc > 0.0
        acting += on.sum(axis=0)
        first_on = np.argmax(on, axis=0)
        new_act = np.isnan(first_act) & on.any(axis=0)
        first_act[new_act] = t[first_on[new_act]]
        # rows before the driver's path is first unsafe (t < first_unsafe_s)
        unsafe = np.abs(blk_true) > y_L_m
        first_bad = np.where(unsafe.any(axis=0), np.argmax(unsafe, axis=0), K)
        first_bad[~np.isnan(unsafe_at)] = 0  # unsafe in an earlier block: no row counts
        safe_rows = np.arange(K)[:, None] < first_bad[None, :]
        np.maximum(before, np.where(safe_rows, blk_dc, 0.0).max(axis=0), out=before)
        new_unsafe = np.isnan(unsafe_at) & (first_bad < K)
        unsafe_at[new_unsafe] = t[first_bad[new_unsafe]]
        dc = blk_dc[K - 1].copy()
    dt_med = float(np.median(np.diff(t_all))) if steps > 1 else 0.0
    metrics = {
        "departed": (cars.max_abs_y_cg_m > road_border_m).astype(float),
        "max_abs_y_cg_m": cars.max_abs_y_cg_m.copy(),
        "max_abs_y_la_m": max_y_la,
        "max_abs_correction_rad": max_dc,
        "max_abs_request_rad": max_request,
        "correction_before_first_unsafe_rad": before,
        "first_unsafe_s": unsafe_at,
        "residual_correction_rad": dc,
        "intervention_time_s": acting * dt_med,
        "first_intervention_s": first_act,
    }
    traces = None if rows is None else [_trace(rows, t_all, i) for i in range(n)]
    return BatchResult(scenario, method, cases, metrics, traces)


def _trace(rows: dict[str, FloatArray], t: FloatArray, i: int) -> Trace:
    c = {k: v[:, i].copy() for k, v in rows.items()}
    return trace_from_columns(t.copy(), c)
