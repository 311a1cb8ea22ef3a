"""One preparation step of the HIL tier run on the host as a subprocess, reported in a line.

The steps (:mod:`tools.hil.bytecode`, :mod:`tools.hil.precompute`) only save the guest time:
a failed one does not stop the tier, it is named on the runner's "prepared" line.
"""

from __future__ import annotations

import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Literal

__all__ = ["run_step"]


def run_step(
    argv: Sequence[str],
    cwd: Path,
    env: Mapping[str, str],
    timeout_s: float,
    what: str,
    tail_of: Literal["stdout", "stderr"] = "stdout",
) -> str | None:
    """Run ``argv`` in ``cwd``; None when it exits 0, else a one-line reason naming ``what``
    and the last line of its ``tail_of`` output."""
    try:
        done = subprocess.run(
            list(argv), cwd=cwd, env=dict(env), capture_output=True, text=True,
            timeout=timeout_s,
        )  # fmt: skip
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"{what}: {exc}"
    if done.returncode == 0:
        return None
    output = done.stdout if tail_of == "stdout" else done.stderr
    last = (output.strip().splitlines() or ["(no output)"])[-1]
    return f"{what} exited {done.returncode}: {last}"
