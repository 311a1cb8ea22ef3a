"""Fixtures of the HIL tier, which runs on a real SocketCAN ``vcan0``.

Every test in this folder is marked ``hil`` here, and skips when ``vcan0`` is absent, so a
plain ``pytest`` on a host without CAN still passes. ``rda hil`` sets ``RDA_HIL_REQUIRE_VCAN=1``,
which turns that skip into a failure: a HIL run that tested nothing must not look green.

The node processes are forked from one :class:`rda.zygote.Zygote` per session, started by the
first fixture of all (before the bus monitors start their threads): a fresh interpreter spends
20-25 s on imports in the emulated guest. ``RDA_ZYGOTE=0`` starts fresh ones instead.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Final

import pytest

from rda.zygote import NODE_PRELOAD, Zygote
from tools.hil.vm import host_has_vcan

CHANNEL = "vcan0"
HERE = Path(__file__).resolve().parent


#: each run's cost in the guest [s]: the run and the tests that share it (``hil_run`` marks),
#: measured 2026-12-15 13:00 UTC with two workers (``tools.hil``; report.xml), less the
#: checks of the logs that now run on the host (``tests/hil/logs``). The workers' lanes are
#: balanced on these; a run missing here is a collection error.
RUN_COST_S: Final[Mapping[str, float]] = {
    "faults": 65.0, "fig10": 61.0, "injected": 40.0, "restart": 39.0, "fig9": 31.0,
    "rda-run": 26.0, "smoke": 9.5, "bus": 9.5,
}  # fmt: skip


def lanes(workers: int, costs: Mapping[str, float] = RUN_COST_S) -> dict[str, str]:
    """Run name -> lane (``lane0`` .. ``lane{workers-1}``): the longest run first, each onto
    the least-loaded lane (LPT, the classic greedy for parallel machines).

    pytest-xdist's ``loadgroup`` keeps one ``xdist_group`` on one worker, but hands the groups
    out two at a time as it pleases (with one group per run, the two workers ended 40-60 s
    apart). With one group per lane and as many lanes as workers, each worker takes one lane,
    and the lanes are balanced on the measured costs.
    """
    if workers < 1:
        raise ValueError(f"expected at least one worker, but got {workers}")
    load = [0.0] * workers
    out: dict[str, str] = {}
    for run, cost in sorted(costs.items(), key=lambda kv: (-kv[1], kv[0])):
        lane = min(range(workers), key=lambda i: (load[i], i))
        out[run] = f"lane{lane}"
        load[lane] += cost
    return out


def _run_name(item: pytest.Item) -> str | None:
    mark = item.get_closest_marker("hil_run")
    return str(mark.args[0]) if mark is not None and mark.args else None


@pytest.hookimpl(tryfirst=True)  # before `-m hil` deselects by marker, and xdist groups
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    hil = [item for item in items if HERE in item.path.resolve().parents]
    for item in hil:
        item.add_marker(pytest.mark.hil)
    # set in each pytest-xdist worker, which is where the collection happens
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or "1")
    if workers < 2:
        return
    lane_of = lanes(workers)
    for item in hil:
        run = _run_name(item)
        if run is None:
            continue
        if run not in lane_of:
            raise pytest.UsageError(
                f"{item.nodeid}: expected its hil_run {run!r} in tests/hil/conftest.py "
                f"RUN_COST_S ({', '.join(RUN_COST_S)}), to balance the workers"
            )
        item.add_marker(pytest.mark.xdist_group(lane_of[run]))


def worker_channel(environ: Mapping[str, str] = os.environ) -> str:
    """This pytest process's channel: with pytest-xdist, worker ``gwN`` takes the N-th of
    ``RDA_HIL_CHANNELS`` (``rda hil --workers`` brings up one per worker), so parallel workers
    never share a bus; without it, the first (``vcan0``)."""
    channels = [c for c in environ.get("RDA_HIL_CHANNELS", CHANNEL).split(",") if c]
    worker = environ.get("PYTEST_XDIST_WORKER", "gw0")
    index = int(worker[2:]) if re.fullmatch(r"gw[0-9]+", worker) else 0
    if index >= len(channels):
        raise pytest.UsageError(
            f"expected a channel for xdist worker {worker} in RDA_HIL_CHANNELS, but got "
            f"{channels} (run the tier with `rda hil --workers N`)"
        )
    return channels[index]


@pytest.fixture(scope="session")
def vcan_channel() -> str:
    """The SocketCAN channel this process's HIL tests use (:func:`worker_channel`)."""
    return worker_channel()


@pytest.fixture(scope="session")
def _vcan_present(vcan_channel: str) -> bool:
    return host_has_vcan(vcan_channel)


def _skip_or_fail_without_vcan(present: bool, channel: str) -> None:
    if present:
        return
    reason = f"no SocketCAN {channel} on this host (`rda hil` boots a VM with one)"
    if os.environ.get("RDA_HIL_REQUIRE_VCAN"):
        pytest.fail(reason)
    pytest.skip(reason)


@pytest.fixture(scope="session", autouse=True)
def _node_zygote(_vcan_present: bool) -> Iterator[Zygote | None]:
    """The session's zygote for :class:`tests.hil.helpers.Nodes` (None: fresh interpreters).

    Session-wide and autouse, so it is set up before the module fixtures that start threads;
    it forks only when there is a ``vcan0`` to run nodes on. The helpers are imported here,
    not at the top: pytest-xdist's controller imports this file too, and never runs a node
    (numpy, cantools and python-can cost it ~30 s in the emulated guest)."""
    from tests.hil import helpers

    zygote = Zygote.start(NODE_PRELOAD) if _vcan_present else None
    helpers.use_zygote(zygote)
    try:
        yield zygote
    finally:
        helpers.use_zygote(None)
        if zygote is not None:
            zygote.close()


@pytest.fixture(autouse=True)
def _needs_vcan(_vcan_present: bool, vcan_channel: str) -> None:
    _skip_or_fail_without_vcan(_vcan_present, vcan_channel)


@pytest.fixture(scope="session")
def vcan_required(_vcan_present: bool, vcan_channel: str) -> str:
    """The channel, for fixtures wider than one test (a module's shared run).

    Such fixtures are set up before the autouse ``_needs_vcan`` of their first test, so they
    ask for this one: it skips (fails under ``rda hil``) the same way when ``vcan0`` is absent.
    """
    _skip_or_fail_without_vcan(_vcan_present, vcan_channel)
    return vcan_channel


@pytest.fixture(scope="session")
def hil_out(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Where artefacts go: ``$RDA_HIL_OUT`` (set by ``rda hil``), else a temporary folder."""
    env = os.environ.get("RDA_HIL_OUT")
    out = Path(env) if env else tmp_path_factory.mktemp("hil")
    out.mkdir(parents=True, exist_ok=True)
    return out


class Candump:
    """A real ``candump -L`` on one channel; :meth:`stop` leaves its log at :attr:`path`.

    ``args`` are more candump options, e.g. ``("-r", str(64 << 20))`` for a larger socket
    receive buffer when a burst must not overflow it.

    While it runs, candump writes to :attr:`live_path`, a file in a local scratch folder, and
    :meth:`stop` copies it to :attr:`path`. candump flushes every frame, one ``write`` each;
    in the guest the out folder is a 9p share mounted ``sync``, where one flushed line took
    ~460 us of the host's QEMU against ~15 us in the guest's own ``/tmp``, ~8 a period.
    """

    def __init__(self, channel: str, path: Path, args: Sequence[str] = ()) -> None:
        exe = shutil.which("candump")
        if exe is None:
            pytest.fail("candump is not on PATH (Debian package can-utils)")
        self.channel = channel
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._scratch = Path(tempfile.mkdtemp(prefix="rda-candump-"))
        self.live_path = self._scratch / path.name
        before = _receivers(channel)
        argv = [exe, "-L", *args, channel]
        with self.live_path.open("wb") as log:
            self._proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.PIPE)
        self._wait_bound(before)

    def _wait_bound(self, before: int | None) -> None:
        """Return once candump's socket is bound, so no frame sent after this is missed."""
        deadline = time.monotonic() + 30.0  # python and candump start slowly under emulation
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                err = self._proc.stderr.read().decode() if self._proc.stderr else ""
                pytest.fail(f"candump exited with {self._proc.returncode}: {err.strip()}")
            now = _receivers(self.channel)
            if before is None or now is None:  # no /proc/net/can here: give it a moment
                time.sleep(0.5)
                return
            if now > before:
                return
            time.sleep(0.01)
        self.stop()
        pytest.fail(f"candump did not bind to {self.channel} within 30 s")

    def stop(self) -> Path:
        """SIGINT candump, as a user's Ctrl-C would, wait for it to flush its log, and copy
        the log to :attr:`path` (once: a second call only returns the path)."""
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc.stderr is not None:
            self._proc.stderr.close()
        if self.live_path.exists():
            shutil.copyfile(self.live_path, self.path)
            shutil.rmtree(self._scratch, ignore_errors=True)
        return self.path


def _receivers(channel: str) -> int | None:
    """How many sockets receive everything on ``channel``, per the kernel's CAN proc file."""
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return None
    return sum(1 for line in text.splitlines() if line.split()[:1] == [channel])


@pytest.fixture
def candump(request: pytest.FixtureRequest, hil_out: Path, vcan_channel: str) -> Iterator[Candump]:
    """A running ``candump -L vcan0`` logging to ``hil_out/candump/<test>.log``.

    ``candump.stop()`` ends it and returns the log's path; teardown stops it if the test
    did not.
    """
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", request.node.name)
    dump = Candump(vcan_channel, hil_out / "candump" / f"{name}.log")
    try:
        yield dump
    finally:
        dump.stop()
