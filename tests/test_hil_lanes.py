"""How the HIL tier's runs are spread over pytest-xdist workers (tests/hil/conftest.py).
These run without vcan0."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.hil.conftest import RUN_COST_S, lanes

ROOT = Path(__file__).resolve().parents[1]


def loads(assignment: dict[str, str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for run, lane in assignment.items():
        out[lane] = out.get(lane, 0.0) + RUN_COST_S[run]
    return out


@pytest.mark.parametrize("workers", [1, 2, 3, 4])
def test_every_run_gets_a_lane_and_the_lanes_are_balanced(workers: int) -> None:
    assignment = lanes(workers)
    assert set(assignment) == set(RUN_COST_S)
    load = loads(assignment)
    assert set(load) == {f"lane{i}" for i in range(min(workers, len(RUN_COST_S)))}
    # LPT: no lane exceeds the mean by more than the longest single run
    mean = sum(RUN_COST_S.values()) / workers
    assert max(load.values()) <= mean + max(RUN_COST_S.values())
    assert lanes(workers) == assignment  # the same in every worker: xdist checks collections


def test_two_lanes_end_within_the_smallest_run_of_each_other() -> None:
    load = loads(lanes(2))
    assert abs(load["lane0"] - load["lane1"]) <= min(RUN_COST_S.values())
    assert lanes(2)["fig10"] != lanes(2)["faults"]  # the two longest runs never share a lane


def collect(extra_test: str | None) -> subprocess.CompletedProcess[str]:
    args = ["tests/hil"]
    if extra_test is not None:
        # not a test_*.py name: no other collection of tests/hil picks it up meanwhile
        path = ROOT / "tests" / "hil" / f"_lane_probe_{os.getpid()}.py"
        path.write_text(extra_test)
        args = [str(path.relative_to(ROOT))]
    env = {**os.environ, "PYTEST_XDIST_WORKER_COUNT": "2"}
    try:
        return subprocess.run(
            [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
             "-m", "hil", *args],
            cwd=ROOT, env=env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        if extra_test is not None:
            path.unlink()


def test_every_run_of_the_tier_has_a_cost() -> None:
    done = collect(None)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "test_each_fault_on_vcan0_as_in_the_matrix" in done.stdout  # the tier, collected


def test_a_run_without_a_cost_is_a_collection_error() -> None:
    probe = "import pytest\n\n@pytest.mark.hil_run('nowhere')\ndef test_x():\n    pass\n"
    done = collect(probe)
    assert done.returncode != 0
    assert "hil_run 'nowhere'" in done.stdout + done.stderr and "RUN_COST_S" in done.stderr
