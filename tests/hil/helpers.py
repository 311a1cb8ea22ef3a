"""Processes for the HIL tests: node processes that never outlive a test, a live bus monitor
that says where a run has got to, and the can-utils injectors.

Python inside the emulated guest is slow to start (a node process spends 20-70 s importing
numpy, scipy and python-can), so the tests start few processes and share each run between
several checks. Nothing here measures or asserts speed: waits are bounded only so that a
broken run ends (``HANG_S``), never to decide pass or fail.

* :class:`Nodes` starts ``python -m rda.cli gateway|vehicle ...`` as processes, each in its
  own process group, with its output in a file, and SIGTERMs then SIGKILLs whatever is still
  running when the ``with`` block ends (the parent-death signal covers a killed test run).
  They are forked from the session's :class:`rda.zygote.Zygote` (:func:`use_zygote`, set by
  ``conftest.py`` before any thread starts), which has imported all that once; without one
  (``RDA_ZYGOTE=0``) each is a fresh interpreter.
* :class:`BusMonitor` reads a few IDs (kernel-filtered) in a thread and keeps the latest frame
  of each, so a test can act at a known point of a lock-step run ("SimSync cycle >= 100").
  :meth:`BusMonitor.barrier` returns once every frame sent before it has reached the monitor
  (it sends a marker with ``cansend`` and waits for it: an ordering argument, not a delay).
* :func:`cansend` and :func:`cangen` run the real can-utils tools.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import can

from busnode.bus import open_bus, receive_filters, shutdown_bus
from rda.child import ChildProcess, start
from rda.wiring import NodePlan, node_argv
from rda.zygote import Zygote

#: bounds how long a broken run may hang; never a pass/fail threshold
HANG_S = 900.0
#: how long a node gets to act on SIGTERM (write its last frames and its stats) before SIGKILL
TERM_GRACE_S = 60.0
#: an 11-bit ID the DBC does not use: the monitor's barrier marker
MARKER_ID = 0x7F0
#: how often a wait looks at the monitor's frames
POLL_S = 0.02


_zygote: Zygote | None = None


def use_zygote(zygote: Zygote | None) -> None:
    """Fork the nodes from ``zygote`` from now on (None: start fresh interpreters)."""
    global _zygote
    _zygote = zygote


def rda_argv(*args: str) -> list[str]:
    """``python -m rda.cli ARGS``, with this interpreter (the venv's, in the guest too)."""
    return [sys.executable, "-m", "rda.cli", *args]


def run_command(
    argv: Sequence[str], timeout_s: float = HANG_S, *, fork: bool = True
) -> subprocess.CompletedProcess[str]:
    """``subprocess.run(argv, capture_output=True, text=True)``, forked from the session's
    zygote when ``fork`` and ``argv`` is ``python -m ...`` (an ``rda`` command starts in a
    second, not after ~20 s of imports in the emulated guest; :func:`rda.child.start`); a
    command outliving ``timeout_s`` is killed, with its process group."""
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        proc = start(argv, out.fileno(), err.fileno(), _zygote if fork else None)
        try:
            status = proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            raise
        out.seek(0)
        err.seek(0)
        text = (out.read().decode(errors="replace"), err.read().decode(errors="replace"))
        return subprocess.CompletedProcess(list(argv), status, *text)


def socketcan_args(channel: str) -> list[str]:
    return ["--interface", "socketcan", "--channel", channel]


class Node:
    """One node process: its own process group, output (stdout + stderr) in ``out_path``."""

    def __init__(
        self, name: str, argv: Sequence[str], out_path: Path, stats_path: Path | None
    ) -> None:
        self.name = name
        self.argv = list(argv)
        self.out_path = out_path
        self.stats_path = stats_path
        self.started_s = time.monotonic()
        with out_path.open("wb") as out:  # the node's own copy stays open; ours closes
            self.proc: ChildProcess = start(self.argv, out.fileno(), out.fileno(), _zygote)
        self.paused = False

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig: signal.Signals) -> None:
        """Send ``sig`` to the node's process group (while it is not reaped: no pid reuse)."""
        if self.proc.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, sig)

    def pause(self) -> None:
        """SIGSTOP the node and return once the kernel shows it stopped: it sends nothing more."""
        self.signal(signal.SIGSTOP)
        self.paused = True
        deadline = time.monotonic() + HANG_S
        while _state(self.pid) not in ("T", None) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert _state(self.pid) in ("T", None), f"{self.name} did not stop"

    def resume(self) -> None:
        self.signal(signal.SIGCONT)
        self.paused = False

    def kill(self) -> int:
        """SIGKILL, as a crash would: no last frames, no stats file. Returns the exit status."""
        self.signal(signal.SIGKILL)
        return self.proc.wait()

    def stop(self, grace_s: float = TERM_GRACE_S) -> int:
        """SIGTERM (after SIGCONT, if paused), then SIGKILL after ``grace_s``; always reaps."""
        if self.proc.poll() is None:
            self.resume()
            self.signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.signal(signal.SIGKILL)
                self.proc.wait()
        return self.proc.wait()  # reaped by now: its status

    def wait(self, timeout_s: float = HANG_S) -> int:
        """Wait for the node to exit by itself; SIGKILL it if it outlives ``timeout_s``."""
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(
                f"{self.name} still ran after {timeout_s:.0f} s; killed. {self.tail()}"
            ) from None

    def output(self) -> str:
        try:
            return self.out_path.read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, lines: int = 15) -> str:
        text = "\n".join(self.output().splitlines()[-lines:])
        return f"last output of {self.name} ({self.out_path}):\n{text}"

    def stats(self) -> dict[str, Any]:
        """The node's ``--stats-json`` file (it writes it on a clean exit)."""
        assert self.stats_path is not None, f"{self.name} was started without --stats-json"
        assert self.stats_path.is_file(), f"{self.name} wrote no stats. {self.tail()}"
        stats: dict[str, Any] = json.loads(self.stats_path.read_text())
        return stats

    def check_clean_exit(self) -> None:
        """Exit status 0, and no traceback or unclosed-bus warning in its output."""
        status = self.proc.returncode
        assert status == 0, f"{self.name} exited with {status}. {self.tail()}"
        text = self.output()
        for bad in ("Traceback", "not properly shut down"):
            assert bad not in text, f"{bad!r} in the output of {self.name}. {self.tail(40)}"


def _state(pid: int) -> str | None:
    """The process state letter from /proc (``T`` = stopped), None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return text.rpartition(")")[2].split()[0]


class Nodes:
    """The node processes of one run; none outlives the ``with`` block.

    Parameters
    ----------
    folder
        Where each node's output (``NAME.out``) and stats (``NAME.json``) go.
    bus_args
        The nodes' bus options, e.g. :func:`socketcan_args`.
    """

    def __init__(self, folder: Path, bus_args: Sequence[str]) -> None:
        self.folder = folder
        self.bus_args = list(bus_args)
        self.started: list[Node] = []
        folder.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, command: str, *args: str) -> Node:
        """Start ``rda COMMAND ARGS --stats-json folder/NAME.json`` on the run's bus."""
        stats = self.folder / f"{name}.json"
        stats.unlink(missing_ok=True)
        argv = rda_argv(command, *self.bus_args, *args, "--stats-json", str(stats))
        node = Node(name, argv, self.folder / f"{name}.out", stats)
        self.started.append(node)
        return node

    def start_planned(self, name: str, node: Literal["gateway", "vehicle"], plan: NodePlan,
                      *extra: str) -> Node:  # fmt: skip
        """Start ``node`` of ``plan`` with the command line ``rda run`` would give it
        (:func:`rda.wiring.node_argv`), on the run's bus, plus ``extra`` options."""
        stats = self.folder / f"{name}.json"
        stats.unlink(missing_ok=True)
        argv = [*node_argv(node, plan, self.bus_args, stats), *extra]
        started = Node(name, argv, self.folder / f"{name}.out", stats)
        self.started.append(started)
        return started

    def __enter__(self) -> Nodes:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        for node in self.started:
            node.stop(grace_s=10.0)


# --- watching a run --------------------------------------------------------------------------


class BusMonitor:
    """The latest frame of each of a few IDs, read in a thread through a kernel filter.

    Only raw frames are kept (decoding costs CPU the slow guest's nodes need); tests decode
    the few they look at. The marker ID of :meth:`barrier` is always in the filter.
    """

    def __init__(self, bus_kwargs: dict[str, Any], ids: Sequence[int]) -> None:
        self.bus = open_bus(bus_kwargs, receive_ids=[*ids, MARKER_ID])
        self.latest: dict[int, can.Message] = {}
        self.counts: dict[int, int] = {}
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="bus-monitor", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.bus.recv(timeout=0.1)
                if msg is None:
                    continue
                with self._lock:
                    self.latest[msg.arbitration_id] = msg
                    self.counts[msg.arbitration_id] = self.counts.get(msg.arbitration_id, 0) + 1
        except BaseException as exc:  # reported by the next wait
            self.error = exc

    def wait_until(
        self, predicate: Callable[[BusMonitor], bool], what: str, timeout_s: float = HANG_S
    ) -> None:
        """Return once ``predicate(self)`` holds (polled; include "a node exited" in it);
        fail after ``timeout_s``, which only bounds a hang."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if predicate(self):
                    return
            if self.error is not None:
                raise AssertionError(f"the bus monitor failed: {self.error!r}")
            if time.monotonic() > deadline:
                raise AssertionError(f"waited {timeout_s:.0f} s for {what}: a hang")
            time.sleep(POLL_S)

    def barrier(self, channel: str, tag: bytes = b"") -> None:
        """Return once every frame sent on ``channel`` before this call has reached us.

        A marker frame (ID :data:`MARKER_ID`, data ``tag``, which also marks the place in a
        candump log) goes out with ``cansend`` after them; frames reach a socket in the order
        they were sent, so once the marker is here, so is everything before it.
        """
        with self._lock:
            before = self.counts.get(MARKER_ID, 0)
        cansend(channel, can.Message(arbitration_id=MARKER_ID, is_extended_id=False, data=tag))
        self.wait_until(lambda m: m.count(MARKER_ID) > before, f"the barrier marker {tag!r}")

    def watch(self, ids: Sequence[int]) -> None:
        """Read only ``ids`` (and the marker) from now on: the kernel drops the rest before
        this process wakes. The latest frames and counts of other IDs stay as they were."""
        self.bus.set_filters(receive_filters([*ids, MARKER_ID]))

    def last(self, can_id: int) -> can.Message | None:
        with self._lock:
            return self.latest.get(can_id)

    def count(self, can_id: int) -> int:
        with self._lock:
            return self.counts.get(can_id, 0)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10.0)
        shutdown_bus(self.bus)

    def __enter__(self) -> BusMonitor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- can-utils -------------------------------------------------------------------------------


def can_tool(name: str) -> str:
    exe = shutil.which(name)
    assert exe is not None, f"{name} is not on PATH (Debian package can-utils)"
    return exe


def frame_text(msg: can.Message) -> str:
    """``msg`` in cansend's syntax: ``110#0102A0``, ``12345678#..`` for a 29-bit ID."""
    can_id = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    return f"{can_id}#{bytes(msg.data).hex().upper()}"


def cansend(channel: str, msg: can.Message) -> None:
    """Send one frame with can-utils ``cansend``."""
    argv = [can_tool("cansend"), channel, frame_text(msg)]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=HANG_S, check=False)
    assert done.returncode == 0, f"{' '.join(argv)} exited {done.returncode}: {done.stderr}"


def cangen(channel: str, *args: str) -> None:
    """Run can-utils ``cangen CHANNEL ARGS`` to its end (give it ``-n COUNT``)."""
    argv = [can_tool("cangen"), channel, *args]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=HANG_S, check=False)
    assert done.returncode == 0, f"{' '.join(argv)} exited {done.returncode}: {done.stderr}"


# --- the kernel's receive lists --------------------------------------------------------------


def kernel_filters(channel: str) -> list[tuple[int, int]]:
    """(can_id, can_mask) of every receive filter on ``channel`` that is not receive-all.

    From the kernel's receive lists: ``rcvlist_sff`` (exact 11-bit IDs, when the mask also
    covers the EFF and RTR flags) and ``rcvlist_fil`` (other masks; python-can's filters with
    ``extended: False`` land here, with mask 0x800007FF).
    """
    text = ""
    for name in ("rcvlist_sff", "rcvlist_fil"):
        with contextlib.suppress(OSError):
            text += Path(f"/proc/net/can/{name}").read_text()
    out = []
    for line in text.splitlines():
        fields = line.split()
        if len(fields) >= 3 and fields[0] == channel:
            with contextlib.suppress(ValueError):
                out.append((int(fields[1], 16), int(fields[2], 16)))
    return out


def receive_all_sockets(channel: str) -> int:
    """How many sockets on ``channel`` receive every frame (rcvlist_all)."""
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return 0
    return sum(1 for line in text.splitlines() if line.split()[:1] == [channel])
