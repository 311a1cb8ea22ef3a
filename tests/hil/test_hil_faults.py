"""The fault matrix on SocketCAN vcan0: ``rda run --inject`` with the two nodes as processes.

One run of fig9 (the gateway corrects from ~4 s), 26 s long, with every fault of the car's
sensors in turn, 2 s apart, each window followed by the gateway's recovery: a frozen camera, a
camera dropout, a camera quality of none, a speed outside the certified range, a CRC burst on
the steering angle, an out-of-range and a not-available camera value, steering and speed
loss, a counter jump; and last a stall of the gateway process, which its deadline supervision
answers with FAULT (tests.test_fault_matrix.SEQUENCE_FAULTS). The expectations are the
in-process fault matrix's rows for the same faults (tests/test_fault_matrix.py): the same
mode sequence, fault bits and reaction bound, the output within the speed-scheduled
authority and rate, the car on the road, and every frame each node says it sent in the log.
(The can-utils injections, ``cansend``/``cangen``/``canplayer``, are in test_hil_nodes.py.)
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.hil.helpers import run_command
from tests.test_fault_matrix import SEQUENCE_ARGS, check_sequence_run

#: one module run, one pytest-xdist worker (``rda hil --workers``)
pytestmark = pytest.mark.hil_run("faults")

RUN_TIMEOUT_S = 900.0  # bounds a hang only; under emulation node imports take a minute


@pytest.fixture(scope="module")
def fault_run(vcan_required: str, hil_out: Path) -> dict[str, Any]:
    log = hil_out / "candump" / "rda-run-faults.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    summary = hil_out / "rda-run-faults.json"
    # a fresh interpreter, as a user starts it (forked from the zygote it was no faster: the
    # run's lock step, not its start, is what costs here)
    out = run_command(
        [sys.executable, "-m", "rda.cli", "run", *SEQUENCE_ARGS, "--transport", "socketcan",
         "--channel", vcan_required, "--log", str(log), "--summary-json", str(summary)],
        RUN_TIMEOUT_S, fork=False,
    )  # fmt: skip
    (hil_out / "rda-run-faults.out").write_text(out.stdout + out.stderr)
    assert out.returncode == 0, out.stderr[-2000:]
    result: dict[str, Any] = json.loads(summary.read_text())
    return result


def test_each_fault_on_vcan0_as_in_the_matrix(fault_run: dict[str, Any]) -> None:
    check_sequence_run(fault_run)
    assert fault_run["transport"] == "socketcan"
