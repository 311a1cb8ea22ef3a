"""The offline closed loop for N vehicles at once: :class:`vehicle_sim.batch.BatchVehicles`
and the gateway's own :class:`gateway.control_law.ControlLaw` with ``n=N``.

This is :func:`rda.simulation.simulate` vectorised, period for period in the same order
(measure, law, actuator, plant), so vehicle ``i`` of a batch is a single ``rda simulate`` run
with ``cases[i]`` to floating-point rounding (tests/test_batch.py). The summary metrics are
those of :func:`rda.trace.summarize`, reduced as the run goes so no trace need be kept.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import ControllerBank, load_bank
from rda.simulation import trace_from_columns
from rda.trace import Trace
from vehicle_model.highway import HIGHWAY
from vehicle_sim.batch import Y_CG, Y_LA, BatchVehicles, VehicleCase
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
    "correction_before_first_unsafe_rad",
    "first_unsafe_s",
    "residual_correction_rad",
    "intervention_time_s",
    "first_intervention_s",
)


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
    speed = cars.speed_mps
    t_all = np.array([k * dt for k in range(steps)])
    nan = np.full(n, np.nan)
    max_y_la, max_dc, before = np.zeros(n), np.zeros(n), np.zeros(n)
    unsafe_at, first_act, acting = nan.copy(), nan.copy(), np.zeros(n)
    dc = np.zeros(n)
    rows: dict[str, FloatArray] | None = None
    if keep_traces:
        names = ("dd", "dc", "ycg", "yla", "est", "true", "ycg_true", "applied", "cam")
        rows = {k: np.full((steps, n), np.nan) for k in names}
    for k0 in range(0, steps, BLOCK_PERIODS):
        K = min(BLOCK_PERIODS, steps - k0)
        cars.begin_block(k0, K)
        blk_dc, blk_yla, blk_true = np.empty((K, n)), np.empty((K, n)), np.empty((K, n))
        for i in range(K):
            dd, y_cam, age, applied = cars.measure()
            applied_prev = applied.copy()
            out = law.step(y_cam, dd, applied_prev, speed, age)
            assert not isinstance(out, float)
            blk_dc[i], blk_yla[i], blk_true[i] = out, cars.x[Y_LA], cars.shadow[Y_LA]
            if rows is not None:
                for name, v in (
                    ("dd", dd), ("dc", out), ("ycg", cars.x[Y_CG]), ("yla", cars.x[Y_LA]),
                    ("est", law.y_la_desired_est_m), ("true", cars.shadow[Y_LA]),
                    ("ycg_true", cars.shadow[Y_CG]), ("applied", applied_prev), ("cam", y_cam),
                ):  # fmt: skip
                    rows[name][k0 + i] = v
            cars.advance(out.copy())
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
