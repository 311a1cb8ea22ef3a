"""What ``rda campaign`` reports: departure rates with exact bounds, the worst case as a
replayable ``rda simulate`` command, and the distributions of the correction metrics.

The bound is the one-sided exact (Clopper-Pearson) 95 % upper confidence bound on the
departure probability: ``beta.ppf(0.95, k + 1, n - k)`` (``scipy.special.betaincinv``) for
``k`` departures in ``n`` runs (1 when ``k = n``); with no departure in ``n`` runs it is
about ``3 / n``.
"""

from __future__ import annotations

import dataclasses
import shlex
from typing import Any

import numpy as np

from gateway.limits import max_angle_rad
from rda.campaign import CAMPAIGN_RANGES, PLANT_NAMES, CampaignResult
from rda_base.units import DEG_PER_RAD
from vehicle_model.params import TABLE1_RANGES
from vehicle_sim.batch import VehicleCase
from vehicle_sim.sensors import DEFAULT_CHAIN

CONFIDENCE = 0.95
WORST_METRIC = "max_abs_y_cg_m"  #: the worst case is the largest CG excursion [m]
PERCENTILES = (50.0, 95.0, 99.0, 100.0)


def clopper_pearson_upper(k: int, n: int, confidence: float = CONFIDENCE) -> float:
    """One-sided exact upper confidence bound on a binomial proportion.

    >>> round(clopper_pearson_upper(0, 1000), 5)
    0.00299
    """
    from scipy.special import betaincinv  # beta.ppf(q, a, b); scipy.stats takes 0.6 s to import

    if n == 0:
        return 1.0
    return 1.0 if k >= n else float(betaincinv(k + 1, n - k, confidence))


def replay_command(scenario: str, method: str, case: VehicleCase) -> str:
    """The ``rda simulate`` command that reruns one vehicle of a campaign exactly."""
    args = ["rda", "simulate", "--scenario", scenario, "--method", method]
    p = case.params
    for name in PLANT_NAMES:
        args += ["--param", f"{name}={getattr(p, name)!r}"]
    chain = case.sensors
    for name, value in dataclasses.asdict(chain).items():
        if value != getattr(DEFAULT_CHAIN, name) or name in ("camera_latency_s", "camera_noise_m"):
            args += ["--sensor", f"{name}={value!r}"]
    if case.driver_gain != 1.0:
        args += ["--driver-gain", repr(case.driver_gain)]
    if case.driver_time_scale != 1.0:
        args += ["--driver-time-scale", repr(case.driver_time_scale)]
    return shlex.join(args)


def _dist(values: np.ndarray, scale: float = 1.0) -> dict[str, float]:
    v = values[np.isfinite(values)] * scale
    if v.size == 0:
        return {}
    return {f"p{q:g}": float(np.percentile(v, q)) for q in PERCENTILES}


def case_json(case: VehicleCase) -> dict[str, float]:
    out = {name: float(getattr(case.params, name)) for name in PLANT_NAMES}
    out.update(
        camera_latency_s=case.sensors.camera_latency_s,
        camera_noise_m=case.sensors.camera_noise_m,
        camera_seed=int(case.sensors.camera_seed),
        driver_gain=case.driver_gain,
        driver_time_scale=case.driver_time_scale,
    )
    return out


def summarize_campaign(res: CampaignResult) -> dict[str, Any]:
    """The campaign's report as a JSON-ready dict."""
    # the gateway's speed-scheduled authority of each vehicle (gateway/limits.py)
    authority = np.array([max_angle_rad(c.params.u) for c in res.cases])
    # the actuator's own limit (not sampled: every vehicle has the base chain's)
    actuator_max = np.array([c.sensors.actuator_max_angle_rad for c in res.cases])
    runs: list[dict[str, Any]] = []
    worst: dict[str, Any] | None = None
    for (scenario, method), m in res.metrics.items():
        done = res.done[(scenario, method)]
        n = int(done.sum())
        departed = m["departed"][done] > 0.5
        k = int(departed.sum())
        peak = m["max_abs_correction_rad"][done]
        request = m["max_abs_request_rad"][done]
        entry: dict[str, Any] = {
            "scenario": scenario,
            "method": method,
            "vehicles": n,
            "departures": k,
            "departure_rate": k / n if n else None,
            "departure_rate_upper_95": clopper_pearson_upper(k, n),
            "correction_before_first_unsafe_deg": _dist(
                m["correction_before_first_unsafe_rad"][done], DEG_PER_RAD
            ),
            "residual_correction_deg": _dist(m["residual_correction_rad"][done], DEG_PER_RAD),
            "peak_command_deg": _dist(peak, DEG_PER_RAD),
            "peak_request_deg": _dist(request, DEG_PER_RAD),
            "authority_deg": _dist(authority[done], DEG_PER_RAD),
            # what went out beyond the vehicle's authority: must be none (a check)
            "peak_command_over_authority": int(np.count_nonzero(peak > authority[done] + 1e-12)),
            # vehicles whose law asked for more than the authority: the limits acted
            "peak_request_over_authority": int(np.count_nonzero(request > authority[done])),
            # vehicles whose command the actuator could not follow: it saturated (only when
            # --sensor actuator_max_angle_rad sets it below the gateway's authority)
            "peak_command_over_actuator": int(
                np.count_nonzero(peak > actuator_max[done] + 1e-12)
            ),
            "max_abs_y_cg_m": _dist(m["max_abs_y_cg_m"][done]),
        }
        if n:
            idx = np.flatnonzero(done)
            i = int(idx[np.argmax(m[WORST_METRIC][done])])
            case = res.cases[i]
            entry["worst"] = {
                "vehicle": i,
                WORST_METRIC: float(m[WORST_METRIC][i]),
                "departed": bool(m["departed"][i] > 0.5),
                "max_abs_correction_rad": float(m["max_abs_correction_rad"][i]),
                "correction_before_first_unsafe_rad": float(
                    m["correction_before_first_unsafe_rad"][i]
                ),
                "residual_correction_rad": float(m["residual_correction_rad"][i]),
                "case": case_json(case),
                "replay": replay_command(scenario, method, case),
            }
            if worst is None or entry["worst"][WORST_METRIC] > worst[WORST_METRIC]:
                worst = {"scenario": scenario, "method": method, **entry["worst"]}
        runs.append(entry)
    return {
        "n": res.n,
        "seed": res.seed,
        "scenarios": list(res.scenarios),
        "methods": list(res.methods),
        "interrupted": res.interrupted,
        #: why a lost worker stopped it early (the Dask cluster gone, a worker killed)
        "lost": res.lost,
        #: the corners of Table 1's (m, Iz, Cf, Cr) box run: the first min(n, 16) vehicles
        "corners": min(res.n, 16),
        "authority_range_deg": [float(authority.min() * DEG_PER_RAD),
                                float(authority.max() * DEG_PER_RAD)],
        "actuator_max_angle_deg": float(actuator_max.max() * DEG_PER_RAD),
        "complete": all(bool(d.all()) for d in res.done.values()),
        "wall_s": res.wall_s,
        "vehicle_seconds": res.vehicle_seconds,
        "vehicle_seconds_per_s": res.vehicle_seconds / res.wall_s if res.wall_s > 0 else None,
        "workers": res.workers,
        "ranges": {
            **{k: list(TABLE1_RANGES[k]) for k in PLANT_NAMES},
            **{k: list(v) for k, v in CAMPAIGN_RANGES.items()},
        },
        "base_sensors": dataclasses.asdict(res.base_chain),
        #: camera settings every vehicle took from base_sensors instead of sampling them
        "fixed_sensors": list(res.fixed),
        "confidence": CONFIDENCE,
        "runs": runs,
        "worst": worst,
    }


def format_report(rep: dict[str, Any]) -> str:
    """The report as text for the terminal."""
    lines = []
    if rep.get("lost"):
        state = "STOPPED by a lost worker, partial"
    else:
        state = "INTERRUPTED, partial" if rep["interrupted"] else "complete"
    lines.append(
        f"campaign: {rep['n']} vehicles x {len(rep['scenarios'])} scenario(s) x "
        f"{len(rep['methods'])} method(s), seed {rep['seed']} ({state}); "
        f"{rep['wall_s']:.1f} s wall on {rep['workers']}, "
        f"{rep['vehicle_seconds']:.0f} vehicle-seconds ({rep['vehicle_seconds_per_s'] or 0:.0f}/s)"
    )
    if rep.get("fixed_sensors"):
        fixed = ", ".join(f"{k}={rep['base_sensors'][k]!r}" for k in rep["fixed_sensors"])
        lines.append(f"fixed for every vehicle (--sensor), not sampled: {fixed}")
    if rep["corners"] < 16:
        lines.append(
            f"only {rep['corners']} of the 16 corners of Table 1's (m, Iz, Cf, Cr) box were "
            "run (the first vehicles): --n 16 or more runs every one"
        )
    lines.append(
        f"{'scenario':<12} {'method':<9} {'runs':>6} {'departed':>8} {'rate':>8} "
        f"{'95% upper':>9}  {'cbfu p99 deg':>12} {'resid p99 deg':>13} "
        f"{'peak cmd max deg':>16} {'asked > authority':>17}"
    )
    for r in rep["runs"]:
        n = r["vehicles"]
        if not n:
            lines.append(f"{r['scenario']:<12} {r['method']:<9} {0:>6}  (none run)")
            continue
        lines.append(
            f"{r['scenario']:<12} {r['method']:<9} {n:>6} {r['departures']:>8} "
            f"{r['departure_rate']:>8.4f} {r['departure_rate_upper_95']:>9.4f}  "
            f"{r['correction_before_first_unsafe_deg']['p99']:>12.4f} "
            f"{r['residual_correction_deg']['p99']:>13.4f} "
            f"{r['peak_command_deg']['p100']:>16.3f} "
            f"{r['peak_request_over_authority']:>11} of {n:<5}"
        )
    low, high = rep["authority_range_deg"]
    lines.append(
        "(rate: departures / runs; 95% upper: one-sided exact Clopper-Pearson bound; cbfu: "
        "|delta_C| before the driver's path first became unsafe; asked > authority: vehicles "
        f"whose law asked for more than its speed's authority, {low:.2f}-{high:.2f} deg here, "
        "which the gateway let out limited)"
    )
    for r in rep["runs"]:
        if r["vehicles"] and r["peak_command_over_actuator"]:
            lines.append(
                f"{r['scenario']} / {r['method']}: {r['peak_command_over_actuator']} of "
                f"{r['vehicles']} vehicles were sent more than the actuator's "
                f"+-{rep['actuator_max_angle_deg']:.3f} deg (--sensor actuator_max_angle_rad): "
                "it saturated"
            )
    for r in rep["runs"]:
        w = r.get("worst")
        if w is None:
            continue
        verdict = "LEFT THE ROAD" if w["departed"] else "stayed on the road"
        lines.append(
            f"worst case of {r['scenario']} / {r['method']}: vehicle {w['vehicle']}, "
            f"max |y_cg| {w[WORST_METRIC]:.3f} m ({verdict}); replay with:"
        )
        lines.append(f"  {w['replay']}")
    return "\n".join(lines)
