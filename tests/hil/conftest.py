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
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Final

import pytest

from rda.zygote import NODE_PRELOAD, Zygote
from tools.hil.vm import host_has_vcan

CHANNEL = "vcan0"
HERE = Path(__file__).resolve().parent


#: the runs (``xdist_group`` names), longest first as measured in the guest: pytest-xdist
#: hands out groups in collection order (``--no-loadscope-reorder``), so the two workers end
#: close together (longest-first is the classic greedy for two machines); ungrouped tests last
GROUP_ORDER: Final = ("fig10", "faults", "fig9", "injected", "restart", "rda-run")


def _group_rank(item: pytest.Item) -> int:
    mark = item.get_closest_marker("xdist_group")
    name = mark.args[0] if mark is not None and mark.args else None
    return GROUP_ORDER.index(name) if name in GROUP_ORDER else len(GROUP_ORDER)


@pytest.hookimpl(tryfirst=True)  # before `-m hil` deselects by marker
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if HERE in item.path.resolve().parents:
            item.add_marker(pytest.mark.hil)
    hil = [item for item in items if HERE in item.path.resolve().parents]
    if hil:  # a stable sort: the order within a group, and of the other tests, is kept
        others = [item for item in items if HERE not in item.path.resolve().parents]
        items[:] = others + sorted(hil, key=_group_rank)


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
    """A real ``candump -L`` on one channel, logging to :attr:`path`.

    ``args`` are more candump options, e.g. ``("-r", str(64 << 20))`` for a larger socket
    receive buffer when a burst must not overflow it.
    """

    def __init__(self, channel: str, path: Path, args: Sequence[str] = ()) -> None:
        exe = shutil.which("candump")
        if exe is None:
            pytest.fail("candump is not on PATH (Debian package can-utils)")
        self.channel = channel
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        before = _receivers(channel)
        argv = [exe, "-L", *args, channel]
        with path.open("wb") as log:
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
        """SIGINT candump, as a user's Ctrl-C would, and wait for it to flush its log."""
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)
            try:
                self._proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc.stderr is not None:
            self._proc.stderr.close()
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
