"""Work the guest would do slowly, done on the host before the VM boots.

The tier's lock-step runs are compared bit for bit with the offline loop
(:mod:`tests.hil.references`). That loop needs no bus: under the guest's software emulation
it costs ~14 s a scenario and worker, on the host 0.3 s. So the runner computes it here, into
the tier's out folder, which the guest shares; each reference is fingerprinted with the code
it was computed from, and the guest uses it only for the same code.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping
from pathlib import Path

from tools.hil.host_step import run_step

__all__ = ["precompute_references"]

#: the module that writes (and, in the guest, checks and loads) the references
REFERENCES_MODULE = "tests.hil.references"


def precompute_references(
    root: Path,
    out: Path,
    environ: Mapping[str, str] | None = None,
    timeout_s: float = 300.0,
) -> tuple[float, str | None]:
    """Run ``python -m tests.hil.references OUT`` in the checkout at ``root``. Returns the
    seconds it took and, if it failed, a one-line reason (the guest then computes them)."""
    started = time.monotonic()
    argv = [sys.executable, "-m", REFERENCES_MODULE, str(out)]
    env = dict(os.environ if environ is None else environ)
    what = f"python -m {REFERENCES_MODULE}"
    problem = run_step(argv, root, env, timeout_s, what, tail_of="stderr")
    return time.monotonic() - started, problem
