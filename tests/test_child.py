"""Waiting for children (:mod:`rda.child`): ``wait_any`` wakes when a child exits, keeps
its exit status for ``wait``, and times out while they run; ``terminate`` escalates and
always reaps. (A zygote's node: ``tests/test_zygote.py``.)

No timing is asserted: timeouts only bound a hang (:data:`HANG_S`) or are the behaviour
under test (a child that sleeps for minutes has not exited after a short wait).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator

import pytest

from rda import child as child_module
from rda.child import terminate, wait_any

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")

#: bounds a hang; never a pass/fail threshold
HANG_S = 120.0


def python(code: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL,
                            process_group=0)  # fmt: skip


@pytest.fixture(params=["pidfd", "polling"])
def waits(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Both ways ``wait_any`` waits: on pidfds, and by polling where there are none."""
    if request.param == "polling":

        def no_pidfd(pid: int) -> int:
            raise OSError("no pidfd here")

        monkeypatch.setattr(child_module.os, "pidfd_open", no_pidfd)
    return str(request.param)


@pytest.fixture
def sleeper() -> Iterator[subprocess.Popen[bytes]]:
    proc = python("import time; time.sleep(600)")
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait()


def test_wait_any_wakes_when_one_child_exits_and_keeps_its_status(
    waits: str, sleeper: subprocess.Popen[bytes]
) -> None:
    quick = python("raise SystemExit(3)")
    try:
        assert wait_any([sleeper, quick], HANG_S)
        assert quick.wait(timeout=HANG_S) == 3  # the status is still there to collect
        assert sleeper.poll() is None
    finally:
        quick.kill()
        quick.wait()


def test_wait_any_times_out_while_every_child_runs(
    waits: str, sleeper: subprocess.Popen[bytes]
) -> None:
    assert not wait_any([sleeper], 0.05)
    assert sleeper.poll() is None


def test_wait_any_on_an_exited_child_returns_at_once(waits: str) -> None:
    done = python("pass")
    assert done.wait(timeout=HANG_S) == 0
    assert wait_any([done], HANG_S)  # reaped already: poll says so


def test_terminate_reaps_a_child_that_obeys_sigterm(waits: str) -> None:
    proc = python("import time; time.sleep(600)")
    terminate(proc, HANG_S)
    assert proc.returncode == -signal.SIGTERM


def test_terminate_kills_a_child_that_ignores_sigterm(waits: str) -> None:
    read_fd, write_fd = os.pipe()
    code = (
        "import os, signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        f"os.write({write_fd}, b'x'); time.sleep(600)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=[write_fd],
                            process_group=0)  # fmt: skip
    os.close(write_fd)
    try:
        assert os.read(read_fd, 1) == b"x"  # SIGTERM is ignored from here on
        terminate(proc, 0.2)
        assert proc.returncode == -signal.SIGKILL
    finally:
        os.close(read_fd)
        proc.kill()
        proc.wait()
