"""Bytecode for the guest, written on the host before the VM boots.

The guest sees the host's tree read-only, so no Python process in it can cache what it
compiles: every interpreter the tier starts (pytest, its workers, a fresh ``rda run``)
compiled each project module from source, and pytest re-ran its assertion rewriting on the
test modules and on its plugins' modules (hypothesis's among them: pytest rewrites every
module of a distribution that registers a ``pytest11`` entry point). On the host this takes
a few seconds once; under the guest's software emulation it took each pytest process some
18 s of its ~50 s collection (``pytest --collect-only tests/hil`` in the guest: 45-52 s
without these files, 30-33 s with them).

Two steps, neither of which changes what runs:

* ``compileall`` over the checkout's packages (``__pycache__/*.cpython-311.pyc``, as a
  normal import would write them; it writes even when ``PYTHONDONTWRITEBYTECODE`` is set).
* ``pytest --collect-only`` on the tier's tests with bytecode writing on, which leaves
  pytest's own rewritten ``*-pytest-<version>.pyc`` next to each module it rewrote. pytest
  reads those even from a read-only directory, after checking the source's size and mtime.
"""

from __future__ import annotations

import compileall
import os
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

from tools.hil.host_step import run_step

__all__ = ["warm_bytecode"]

#: folders of the checkout never compiled: hidden ones (.venv, .git), outputs, build trees
_SKIP: re.Pattern[str] = re.compile(r"[/\\](\.[^/\\]*|out|build|dist|node_modules)([/\\]|$)")


def warm_bytecode(
    root: Path,
    collect_args: Sequence[str],
    environ: Mapping[str, str] | None = None,
    timeout_s: float = 300.0,
) -> tuple[float, str | None]:
    """Compile the checkout at ``root`` and run ``pytest --collect-only`` with
    ``collect_args`` there, bytecode writing on. Returns the seconds it took and, if the
    collection failed, a one-line reason (the guest's own run will report it in full)."""
    started = time.monotonic()
    packages = sorted(p for p in root.iterdir() if (p / "__init__.py").is_file())
    for package in packages:
        compileall.compile_dir(str(package), quiet=1, rx=_SKIP)
    env = dict(os.environ if environ is None else environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    argv = [sys.executable, "-m", "pytest", "--collect-only", "-q", *collect_args]
    problem = run_step(argv, root, env, timeout_s, "pytest --collect-only")
    return time.monotonic() - started, problem
