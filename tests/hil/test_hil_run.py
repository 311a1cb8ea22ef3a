"""The main job, ``rda run``, on SocketCAN vcan0: what a user with a vcan0 gets.

``--transport auto`` must pick socketcan here (the worker's channel, ``vcan0`` or ``vcan1``,
is up), start the two nodes as processes, and log with python-can; that the log replays
bit-exactly is checked on the host after the VM (``tests/hil/logs``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

#: one module run, one pytest-xdist worker (``rda hil --workers``)
pytestmark = pytest.mark.hil_run("rda-run")

RUN_TIMEOUT_S = 900.0  # bounds a hang only; under emulation node imports take a minute


def rda(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "rda.cli", *args],
        capture_output=True,
        text=True,
        timeout=RUN_TIMEOUT_S,
    )


@pytest.fixture(scope="module")
def run_log(vcan_required: str, hil_out: Path) -> tuple[Path, dict[str, Any]]:
    """Expected: exit 0, socketcan chosen by auto, the car on the road, every frame logged."""
    log = hil_out / "candump" / "rda-run-fig9.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    summary = hil_out / "rda-run-fig9.json"
    out = rda(
        "run", "--scenario", "fig9", "--duration", "6", "--transport", "auto",
        "--channel", vcan_required, "--log", str(log), "--summary-json", str(summary),
        "--quiet",
    )  # fmt: skip
    (hil_out / "rda-run-fig9.out").write_text(out.stdout + out.stderr)
    assert out.returncode == 0, out.stderr[-2000:]
    return log, json.loads(summary.read_text())


def test_rda_run_on_vcan0_keeps_the_car_on_the_road(run_log: tuple[Path, dict[str, Any]]) -> None:
    _, s = run_log
    assert s["transport"] == "socketcan"
    assert s["departed"] is False
    assert s["correction_before_first_unsafe_rad"] == 0.0
    assert s["max_abs_correction_rad"] > 0.0  # fig9 leaves y_L at ~4 s: the gateway acts
    assert s["frames_per_id"]["0x500 SimSync"] == 600
    assert s["frames_per_id"]["0x100 GatewayCorrection"] == 601  # + the shutdown frame
    assert s["e2e_errors"] == {}
    assert s["vehicle_sync_timeouts"] == 0
