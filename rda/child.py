"""Child processes that never outlive their parent: own process group, parent-death signal,
and a terminate that escalates from SIGTERM to SIGKILL and always reaps.

Used for the remote hub and for the nodes ``rda run`` starts. A node can also be forked from
a :class:`rda.zygote.Zygote` (no interpreter start-up, no imports): :func:`spawn` does that
when given one, and the helpers here take either kind of child (:class:`ChildProcess`).
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from typing import IO, TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from rda.zygote import Zygote


class ChildProcess(Protocol):
    """What the project uses of a child: :class:`subprocess.Popen` or
    :class:`rda.zygote.ZygoteChild`."""

    @property
    def pid(self) -> int: ...
    @property
    def returncode(self) -> int | None: ...
    stdout: IO[bytes] | None  #: set by :func:`spawn` to the read end of its pipe

    def poll(self) -> int | None: ...
    def wait(self, timeout: float | None = None) -> int: ...


class LineSink(Protocol):
    """Where :func:`collect_lines` puts each line (a ``deque``, say)."""

    def append(self, line: str, /) -> None: ...


def collect_lines(stream: IO[bytes], lines: LineSink) -> None:
    with contextlib.suppress(ValueError, OSError):  # the pipe was closed by stop()
        for raw in iter(stream.readline, b""):
            lines.append(raw.decode(errors="replace").rstrip())


def wait_any(procs: Sequence[ChildProcess], timeout_s: float) -> bool:
    """Wait until one of ``procs`` has exited or ``timeout_s`` has passed; whether one has.
    Nothing is reaped: ``poll`` or ``wait`` then gives the status.

    The kernel wakes the wait the moment a child exits (a pidfd per child, Linux 5.3+),
    where :meth:`subprocess.Popen.wait` polls with sleeps of up to 50 ms. Where there are no
    pidfds it polls every millisecond.
    """
    if any(proc.poll() is not None for proc in procs):
        return True
    fds: list[int] = []
    try:
        for proc in procs:
            fds.append(os.pidfd_open(proc.pid))
    except (AttributeError, OSError):  # no pidfd here
        for fd in fds:
            os.close(fd)
        deadline_s = time.monotonic() + timeout_s
        while not any(proc.poll() is not None for proc in procs):
            if time.monotonic() >= deadline_s:
                return False
            time.sleep(0.001)
        return True
    try:
        readable, _, _ = select.select(fds, [], [], max(0.0, timeout_s))
        return bool(readable)
    finally:
        for fd in fds:
            os.close(fd)


def terminate(proc: ChildProcess, timeout_s: float) -> None:
    """SIGTERM the process group of ``proc``, wait, then SIGKILL it; reap it either way."""
    try:
        if proc.poll() is None:
            signal_group(proc, signal.SIGTERM)
            if not wait_any([proc], timeout_s):
                signal_group(proc, signal.SIGKILL)
            proc.wait()
    except BaseException:  # interrupted while waiting: do not leave it running
        signal_group(proc, signal.SIGKILL)
        proc.wait()
        raise


def signal_group(proc: ChildProcess, sig: signal.Signals) -> None:
    # Only while proc is not yet reaped: its pid (= its process group id) cannot be reused.
    if proc.returncode is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)


_PR_SET_PDEATHSIG = 1


def parent_death_signal(
    parent_pid: int, sig: signal.Signals = signal.SIGTERM
) -> Callable[[], None] | None:
    """A ``preexec_fn`` asking Linux to send the child ``sig`` when its parent dies; None
    elsewhere. (SIGTERM lets a node say its last words; a campaign's worker takes SIGKILL.)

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
        prctl(_PR_SET_PDEATHSIG, int(sig))
        if os.getppid() != parent_pid:  # the parent died before prctl took effect
            os.kill(os.getpid(), signal.SIGKILL)

    return preexec


def start(
    argv: Sequence[str],
    stdout: int,
    stderr: int,
    zygote: Zygote | None = None,
    *,
    early: bool = False,
) -> ChildProcess:
    """Start ``argv`` in its own process group, its output on the descriptors ``stdout`` and
    ``stderr`` (the caller keeps and closes its own), stdin ``/dev/null``, the environment this
    process's plus ``PYTHONUNBUFFERED=1``, and set to receive SIGTERM if this process dies.

    With a ``zygote``, and ``argv`` of the form it runs (``[sys.executable, "-m", MODULE,
    ...]``), the child is forked from it; otherwise, or if the zygote fails, it is a fresh
    interpreter (:class:`subprocess.Popen`). ``early``: see :meth:`rda.zygote.Zygote.spawn`.
    """
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    if zygote is not None:
        from rda.zygote import ZygoteError

        with contextlib.suppress(ValueError, ZygoteError):
            return zygote.spawn(
                argv, stdin=None, stdout=stdout, stderr=stderr, env=env, early=early
            )
    return subprocess.Popen(
        list(argv),
        stdin=subprocess.DEVNULL,
        stdout=stdout,
        stderr=stderr,
        env=env,
        process_group=0,
        preexec_fn=parent_death_signal(os.getpid()),
    )


def spawn(
    argv: Sequence[str], zygote: Zygote | None = None, *, early: bool = False
) -> ChildProcess:
    """:func:`start` with stdout and stderr together on a pipe, readable as ``.stdout``."""
    read_fd, write_fd = os.pipe()
    try:
        child = start(argv, write_fd, write_fd, zygote, early=early)
    except BaseException:
        os.close(read_fd)
        raise
    finally:
        os.close(write_fd)
    child.stdout = open(read_fd, "rb")  # noqa: SIM115  # as Popen's stdout
    return child
