"""``benchmarks/curve_drift_limits.py``, the experiment the README's "Why fast cars leave the
curve" quotes: it runs the campaign's own sampled cars, so its rows with the gateway's limits
as they are agree with ``rda campaign`` for the same seed."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from rda.campaign import run_campaign

ROOT = Path(__file__).resolve().parents[1]
N = 40


def test_its_first_row_is_the_campaigns_result_for_the_same_cars() -> None:
    out = subprocess.run(
        [sys.executable, "-W", "ignore", str(ROOT / "benchmarks" / "curve_drift_limits.py"),
         "--n", str(N), "--seed", "1"],
        capture_output=True, text=True, timeout=600, cwd=ROOT, check=True,
    ).stdout  # fmt: skip
    rows = [line.split("|")[1:-1] for line in out.splitlines() if line.startswith("| ")]
    rows = [[cell.strip() for cell in row] for row in rows[1:]]  # past the header
    assert [(r[0], r[1]) for r in rows] == [
        ("proposed", "limits as they are"),
        ("proposed", "jerk budget lifted"),
        ("proposed", "acceleration budget lifted"),
        ("proposed", "both lifted"),
        ("proposed", "as they are; band 3.0 m"),
        ("proposed", "as they are; band 2.5 m"),
        ("direct", "limits as they are"),
    ]
    campaign = run_campaign(N, ["curve-drift"], ["proposed", "direct"], seed=1, workers=1)
    for row, method in ((rows[0], "proposed"), (rows[-1], "direct")):
        metrics = campaign.metrics[("curve-drift", method)]
        assert int(row[2]) == int(np.sum(metrics["departed"] > 0))
        assert float(row[4]) == round(float(metrics["max_abs_y_cg_m"].max()), 2)
