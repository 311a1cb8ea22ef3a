"""Fast node start-up (issue 10): the node processes import no scipy, python-control or
matplotlib, neither for ``--help`` nor for a real (short) run on python-can's virtual bus.

``python -X importtime`` lists every module a process imports on its standard error; the
test reads that list. It checks *what* is imported, never how long it took.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: what a node must never import (top-level package names)
FORBIDDEN = frozenset({"scipy", "control", "matplotlib", "slycot", "controller_design"})
#: a short run: ~5 cycles on an in-process bus of its own, no peer needed
RUN_ARGS = ("--interface", "virtual", "--channel", "import-test", "--duration", "0.05")


def imported_modules(*argv: str) -> set[str]:
    """The top-level packages ``python -X importtime ARGV`` imports, after it exits 0."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run(
        [sys.executable, "-X", "importtime", *argv],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    names: set[str] = set()
    assert "import time:" in out.stderr, "expected -X importtime output on stderr"
    for line in out.stderr.splitlines():
        if not line.startswith("import time:") or line.rstrip().endswith("| package"):
            continue
        name = line.rsplit("|", 1)[-1].strip()
        names.add(name.split(".", 1)[0])
    return names


@pytest.mark.parametrize(
    "argv",
    [
        ("-m", "gateway", "--help"),
        ("-m", "vehicle_sim", "--help"),
        ("-m", "rda.cli", "gateway", "--help"),
        ("-m", "rda.cli", "vehicle", "--help"),
        ("-m", "gateway", *RUN_ARGS),
        ("-m", "vehicle_sim", *RUN_ARGS),
        ("-m", "rda.cli", "gateway", *RUN_ARGS),
        ("-m", "rda.cli", "vehicle", *RUN_ARGS),
    ],
    ids=lambda argv: " ".join(argv[1:4]),
)
def test_a_node_imports_no_scipy_control_or_matplotlib(argv: tuple[str, ...]) -> None:
    names = imported_modules(*argv)
    assert "can" in names and "numpy" in names  # it did get as far as the node
    assert not names & FORBIDDEN, f"the node path imports {sorted(names & FORBIDDEN)}"
    # python-can-remote is for remote buses only (~45 ms of start-up, far more in the HIL VM)
    assert "can_remote" not in names


@pytest.mark.parametrize("argv", [("--help",), ("report", "--help"), ("bench", "--help")])
def test_rda_builds_only_the_named_subcommands_parser(argv: tuple[str, ...]) -> None:
    """The other subcommands' options (the nodes' bus options, the method enum) are not built,
    so their imports are not paid."""
    names = imported_modules("-m", "rda.cli", *argv)
    assert not names & {"numpy", "can", "cantools", *FORBIDDEN}, sorted(names)


def test_the_check_can_fail() -> None:
    """The same reading sees scipy when a process does import it."""
    names = imported_modules("-c", "import can, scipy.linalg")
    assert "scipy" in names
