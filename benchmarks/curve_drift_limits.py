"""Why the proposed law lets fast cars leave the curve in curve-drift: an experiment.

    .venv/bin/python benchmarks/curve_drift_limits.py [--n 2000] [--seed 1]

``rda campaign --scenario curve-drift`` finds ~14 % of the sampled cars leaving the road with
``proposed`` and almost none with ``direct``. This runs the same sampled cars
(:func:`rda.campaign.sample_cases`, the campaign's Latin hypercube) through the batch
simulator with ``proposed``: with the gateway's limits as they are, with the jerk budget (the
output's rate limit) lifted, with the acceleration budget (its authority) lifted, with both,
and with the limits as they are but a narrower band ``y_L`` (the DDE's threshold, and the
edge the law aims at when the driver's path is unsafe); then once with ``direct``. It prints,
for each, how many cars left the road (and how many of them drove at 30 m/s or more), the
worst ``max |y_cg|``, where the departed cars' look-ahead went (``max |y_la|``) and the
largest correction. Nothing here changes the gateway: the lifted limits exist only in this script.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from gateway.limits import DEFAULT_LIMITS
from gateway.modes import ModeConfig
from rda.batch import simulate_batch
from rda.campaign import sample_cases
from vehicle_model.highway import HIGHWAY
from vehicle_sim.scenarios import get_scenario

#: a budget no correction reaches: the limit is as good as gone
LIFTED = 1e3


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=2000, help="sampled cars (default 2000)")
    parser.add_argument("--seed", type=int, default=1, help="campaign seed (default 1)")
    args = parser.parse_args()
    if args.n < 1:
        parser.error(f"expected --n >= 1, but got {args.n}")
    cases = sample_cases(args.n, args.seed)
    scenario = get_scenario("curve-drift")
    speed = np.array([c.params.u for c in cases])
    fast = speed >= 30.0
    band = HIGHWAY.safe_limit_m
    runs = [
        ("proposed", "limits as they are", DEFAULT_LIMITS, band),
        ("proposed", "jerk budget lifted", dataclasses.replace(
            DEFAULT_LIMITS, max_lateral_jerk_mps3=LIFTED), band),
        ("proposed", "acceleration budget lifted", dataclasses.replace(
            DEFAULT_LIMITS, max_lateral_accel_mps2=LIFTED), band),
        ("proposed", "both lifted", dataclasses.replace(
            DEFAULT_LIMITS, max_lateral_jerk_mps3=LIFTED, max_lateral_accel_mps2=LIFTED), band),
        ("proposed", "as they are; band 3.0 m", DEFAULT_LIMITS, 3.0),
        ("proposed", "as they are; band 2.5 m", DEFAULT_LIMITS, 2.5),
        ("direct", "limits as they are", DEFAULT_LIMITS, band),
    ]  # fmt: skip
    print(
        f"curve-drift, {args.n} cars (seed {args.seed}), {int(fast.sum())} of them >= 30 m/s;"
        f" band y_L {HIGHWAY.safe_limit_m:g} m, road border {HIGHWAY.road_border_m:g} m"
    )
    print(
        "| method | limits | left the road | of them >= 30 m/s | worst max abs(y_cg) [m] "
        "| departed: max abs(y_la) p50 [m] | peak correction max [deg] |"
    )
    print("|---|---|---|---|---|---|---|")
    for method, label, limits, y_L_m in runs:
        result = simulate_batch(
            scenario, cases, method, y_L_m=y_L_m, mode_config=ModeConfig(limits=limits)
        )
        m = result.metrics
        left = m["departed"] > 0
        y_la = float(np.median(m["max_abs_y_la_m"][left])) if left.any() else float("nan")
        print(
            f"| {method} | {label} | {int(left.sum())} | {int((left & fast).sum())} "
            f"| {m['max_abs_y_cg_m'].max():.2f} | {y_la:.2f} "
            f"| {np.degrees(m['max_abs_correction_rad'].max()):.2f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
