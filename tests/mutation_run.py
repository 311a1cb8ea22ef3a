"""The runner both mutation checks share (``tests/mutation_issue9.py``,
``tests/mutation_issue10.py``): apply one mutant at a time to the sources, run the tests that
must catch it, put the source back.

A mutant is ``(file, original text, mutated text, tests)``: the first occurrence of the
original is replaced; ``tests`` is one or more pytest paths or node ids, separated by spaces.
It counts as killed only when pytest reports failing tests (exit status 1): a collection or
usage error is an ERROR, and an original text no longer in its file is STALE; both fail the
check as a survivor does. The sources run, not a compiled build (``RDA_COMPILED=0``).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

Mutant = tuple[str, str, str, str]


def run_mutants(mutants: Sequence[Mutant]) -> int:
    """Try every mutant, print a line each and a total; 1 if any survived, else 0."""
    env = {**os.environ, "RDA_COMPILED": "0"}
    survivors = 0
    start = time.monotonic()
    for name, original, mutated, tests in mutants:
        path = ROOT / name
        source = path.read_text()
        if original not in source:
            print(f"STALE    {name}: the original text is gone: {original[:60]!r}")
            survivors += 1
            continue
        path.write_text(source.replace(original, mutated, 1))
        try:
            result = subprocess.run(
                [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
                 *tests.split()],
                cwd=ROOT, env=env, capture_output=True, text=True, check=False,
            )  # fmt: skip
        finally:
            path.write_text(source)
        killed = result.returncode == 1
        survivors += not killed
        status = "killed  " if killed else "SURVIVED"
        if result.returncode not in (0, 1):
            status = f"ERROR {result.returncode}"
        print(f"{status} {name}: {mutated.strip()[:70]}", flush=True)
    print(
        f"{len(mutants) - survivors} of {len(mutants)} mutants killed "
        f"in {time.monotonic() - start:.0f} s"
    )
    return 1 if survivors else 0
