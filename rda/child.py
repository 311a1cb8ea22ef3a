"""Child processes that never outlive their parent: own process group, parent-death signal,
and a terminate that escalates from SIGTERM to SIGKILL and always reaps.

Used for the remote hub and for the nodes ``rda run`` starts.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from typing import IO


def collect_lines(stream: IO[bytes], lines: collections.deque[str]) -> None:
    with contextlib.suppress(ValueError, OSError):  # the pipe was closed by stop()
        for raw in iter(stream.readline, b""):
            lines.append(raw.decode(errors="replace").rstrip())


def terminate(proc: subprocess.Popen[bytes], timeout_s: float) -> None:
    """SIGTERM the process group of ``proc``, wait, then SIGKILL it; reap it either way."""
    try:
        if proc.poll() is None:
            signal_group(proc, signal.SIGTERM)
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                signal_group(proc, signal.SIGKILL)
                proc.wait()
    except BaseException:  # interrupted while waiting: do not leave it running
        signal_group(proc, signal.SIGKILL)
        proc.wait()
        raise


def signal_group(proc: subprocess.Popen[bytes], sig: signal.Signals) -> None:
    # Only while proc is not yet reaped: its pid (= its process group id) cannot be reused.
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)


_PR_SET_PDEATHSIG = 1


def parent_death_signal(parent_pid: int) -> Callable[[], None] | None:
    """A ``preexec_fn`` asking Linux to SIGTERM the child when its parent dies; None elsewhere.

    The signal comes when the *thread* that started the child exits: start hubs from the main
    thread, or from a thread that outlives them.
    """
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up before fork, not in the child
    except (OSError, AttributeError):
        return None

    def preexec() -> None:
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os.kill(os.getpid(), signal.SIGKILL)

    return preexec


def spawn(argv: Sequence[str]) -> subprocess.Popen[bytes]:
    """Start ``argv`` in its own process group, output (stdout + stderr) on a pipe, and set to
    receive SIGTERM if this process dies."""
    return subprocess.Popen(
        list(argv),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        process_group=0,
        preexec_fn=parent_death_signal(os.getpid()),
    )
