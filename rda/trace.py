"""A run's time series, as the simulator, the bus logs and the plots all see it.

The CSV columns are the names of :data:`CSV_COLUMNS`, in SI units. The summary metrics are
computed here once, whether the trace came from ``rda simulate`` or a decoded candump log.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

CSV_COLUMNS = (
    "t_s",
    "delta_driver_rad",
    "delta_correction_rad",
    "y_cg_m",
    "y_la_m",
    "y_la_desired_est_m",
    "y_la_desired_true_m",
)


@dataclass
class Trace:
    """Samples at the gateway rate. Unknown values (e.g. not on the bus) are NaN."""

    t_s: FloatArray
    delta_driver_rad: FloatArray
    delta_correction_rad: FloatArray
    y_cg_m: FloatArray
    y_la_m: FloatArray
    y_la_desired_est_m: FloatArray
    y_la_desired_true_m: FloatArray
    extra: dict[str, FloatArray] = field(default_factory=dict)

    def columns(self) -> dict[str, FloatArray]:
        cols = {name: getattr(self, name) for name in CSV_COLUMNS}
        cols.update(self.extra)
        return cols

    def write_csv(self, path: str | Path) -> None:
        cols = self.columns()
        with Path(path).open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(cols.keys())
            for row in zip(*cols.values(), strict=True):
                w.writerow([repr(float(v)) for v in row])


def first_time(mask: NDArray[np.bool_], t_s: FloatArray) -> float | None:
    idx = np.flatnonzero(mask)
    return float(t_s[idx[0]]) if idx.size else None


def _max_abs(values: np.ndarray) -> float | None:
    """The largest finite ``|value|``; None if there is none (a log without that frame)."""
    finite = values[np.isfinite(values)]
    return float(np.max(np.abs(finite))) if finite.size else None


def summarize(
    trace: Trace,
    y_L_m: float,
    road_border_m: float,
    max_abs_y_cg_m: float | None = None,
) -> dict[str, Any]:
    """The metrics of a run.

    ``max_abs_y_cg_m`` may be given from a finer time grid than the trace (the plant rate).
    """
    t = trace.t_s
    dc = np.abs(trace.delta_correction_rad)
    y_cg_max = _max_abs(trace.y_cg_m) if max_abs_y_cg_m is None else max_abs_y_cg_m
    true_path = trace.y_la_desired_true_m
    known = bool(np.isfinite(true_path).any())  # not in a log without SimTruth (a real car's)
    unsafe_at = first_time(np.abs(true_path) > y_L_m, t) if known else None
    before = dc if unsafe_at is None else dc[t < unsafe_at]
    before_unsafe = (float(np.max(before)) if before.size else 0.0) if known else None
    acting = dc > 0.0
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    request = trace.extra.get("delta_request_rad")
    extra: dict[str, Any] = {}
    if request is not None and np.size(request):
        # what the law asked for, before the gateway's limits and fades (gateway/ecu.py)
        extra["max_abs_request_rad"] = float(np.nanmax(np.abs(request)))
        extra["limited_s"] = float(np.count_nonzero(trace.delta_correction_rad != request) * dt)
    return {
        # None when the log has no SimTruth (a real car's): its position is not known
        "departed": None if y_cg_max is None else bool(y_cg_max > road_border_m),
        "max_abs_y_cg_m": y_cg_max,
        "max_abs_y_la_m": _max_abs(trace.y_la_m),  # None: no CameraLane value in the log
        "max_abs_correction_rad": float(np.max(dc)) if dc.size else 0.0,
        # None when the driver's true path is not known (no SimTruth in the log)
        "correction_before_first_unsafe_rad": before_unsafe,
        "first_unsafe_s": unsafe_at,
        "residual_correction_rad": float(dc[-1]) if dc.size else 0.0,
        "intervention_time_s": float(np.count_nonzero(acting) * dt),
        "first_intervention_s": first_time(acting, t),
        "y_L_m": y_L_m,
        "road_border_m": road_border_m,
        **extra,
    }
