"""rda/hub_logger.py: the remote hub that writes the run's log itself.

What a user relies on: the log a logging hub writes holds every frame that crossed the bus,
in the order and with the channel name a logging client's log has; its counts are reported
while it runs and are final once it has stopped; a client that dies mid-send loses nothing
that reached the hub; a log it cannot write is a start-up error in one line. Timeouts only
bound how long a broken test hangs.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from busnode.bus import open_bus, shutdown_bus
from rda import hub_logger
from rda.remote_hub import RemoteHub, _CountLines
from rda_base.errors import OutputError, StartupError, UsageError

REPO = Path(__file__).resolve().parents[1]
WAIT_S = 20.0  # only bounds a hang
SYNC_ID = 0x500


def frames(n: int) -> list[can.Message]:
    """``n`` frames, every fifth a SimSync, each with its index in the payload."""
    return [
        can.Message(
            arbitration_id=SYNC_ID if i % 5 == 4 else 0x100 + i % 4,
            data=i.to_bytes(4, "little") + b"\x00\x01\x02\x03",
            is_extended_id=False,
        )
        for i in range(n)
    ]


def logged(path: Path) -> list[tuple[int, bytes]]:
    return [(m.arbitration_id, bytes(m.data)) for m in can.LogReader(str(path))]


def wait_for(condition: object, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def test_the_hubs_log_is_the_log_a_logging_client_writes(tmp_path: Path) -> None:
    sent = frames(400)
    hub_log, client_log = tmp_path / "hub.log", tmp_path / "client.log"
    with RemoteHub(log_path=hub_log, count_id=SYNC_ID) as hub:
        client = open_bus(hub.bus_kwargs)
        writer = can.Logger(str(client_log), channel="hub0")
        client_count = hub_logger.ProgressListener(None, None)
        notifier = can.Notifier(client, [writer, client_count], timeout=0.01)
        sender, receiver = open_bus(hub.bus_kwargs), open_bus(hub.bus_kwargs)
        try:
            for msg in sent:
                sender.send(msg)
            got = [receiver.recv(WAIT_S) for _ in sent]  # the hub relays as it logs
            wait_for(lambda: hub.logged_frames == len(sent), "the hub's running count")
            # the logging client gets them through a relay of its own: it may still be behind
            wait_for(lambda: client_count.frames == len(sent), "the logging client")
        finally:
            for bus in (sender, receiver):
                shutdown_bus(bus)
            notifier.stop()
            writer.stop()
            shutdown_bus(client)
        assert hub.logged_counted == len(sent) // 5
        assert not hub.log_closed  # still running: the counts so far, not the log's end
    assert hub.log_closed
    assert (hub.logged_frames, hub.logged_counted) == (len(sent), len(sent) // 5)
    expected = [(m.arbitration_id, bytes(m.data)) for m in sent]
    assert [(m.arbitration_id, bytes(m.data)) for m in got if m is not None] == expected
    assert logged(hub_log) == expected == logged(client_log)
    hub_lines, client_lines = hub_log.read_text().splitlines(), client_log.read_text().splitlines()
    # the same line but the timestamp: channel name, ID, payload, direction
    assert [ln.split(" ", 1)[1] for ln in hub_lines] == [ln.split(" ", 1)[1] for ln in client_lines]
    assert hub_lines[0].split()[1] == "hub0"


CHILD = """
import os, signal, sys, can
bus = can.Bus(interface="remote", channel=sys.argv[1], ignore_config=True)
for i in range(int(sys.argv[2])):
    bus.send(can.Message(arbitration_id=0x123, data=i.to_bytes(4, "little"),
                         is_extended_id=False))
os.kill(os.getpid(), signal.SIGKILL)  # no close: the hub reads what is in its socket, then EOF
"""


def test_every_frame_of_a_client_killed_mid_send_is_logged(tmp_path: Path) -> None:
    n = 3000
    log = tmp_path / "r.log"
    with RemoteHub(log_path=log) as hub:
        proc = subprocess.run(
            [sys.executable, "-c", CHILD, hub.url, str(n)], cwd=REPO, timeout=120,
            env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True,
        )  # fmt: skip
        assert proc.returncode == -9, proc.stderr
        # stopped at once: the hub may still be reading the dead client's frames
    assert hub.log_closed
    assert hub.logged_frames == n
    assert [int.from_bytes(data, "little") for _, data in logged(log)] == list(range(n))


def test_a_log_the_hub_cannot_write_is_a_startup_error_and_leaves_no_process(
    tmp_path: Path,
) -> None:
    (tmp_path / "file").write_text("")
    hub = RemoteHub(log_path=tmp_path / "file" / "r.log")
    with pytest.raises(StartupError, match="exited with status 2 while starting: rda hub: error"):
        hub.start()
    assert hub.pid is not None
    with pytest.raises(ProcessLookupError):
        os.kill(hub.pid, 0)


def test_a_hub_writes_its_own_log_only_on_virtual(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="only on 'virtual'"):
        RemoteHub(log_path=tmp_path / "r.log", interface="socketcan")


def test_the_count_line_parses_as_it_is_written() -> None:
    counts = hub_logger.ProgressListener(SYNC_ID, None)
    counts.frames, counts.sync_frames = 12, 3
    hub = RemoteHub(log_path=Path("unused.log"))
    sink = _CountLines(hub)
    sink.append(hub_logger.count_line(counts))
    assert (hub.logged_frames, hub.logged_counted, hub.log_closed) == (12, 3, False)
    sink.append("some other output")
    sink.append(hub_logger.count_line(counts, closed=True))
    assert hub.log_closed
    assert hub.output_tail() == "some other output"


def test_a_log_the_disk_refuses_leaves_the_bus_served_and_says_so(tmp_path: Path) -> None:
    """The hub's log on a disk that refuses its bytes (``/dev/full``): every frame still
    reaches the other client, the hub counts them all, and says why the log is incomplete;
    it exits, closed, as always."""
    full = tmp_path / "full.log"
    full.symlink_to("/dev/full")
    sent = frames(2000)  # several buffers' worth: the writes fail while the hub runs
    with RemoteHub(log_path=full, count_id=SYNC_ID) as hub:
        sender, receiver = open_bus(hub.bus_kwargs), open_bus(hub.bus_kwargs)
        try:
            for msg in sent:
                sender.send(msg)
            got = [receiver.recv(WAIT_S) for _ in sent]
            wait_for(lambda: hub.logged_frames == len(sent), "the hub's running count")
        finally:
            for bus in (sender, receiver):
                shutdown_bus(bus)
    assert [bytes(m.data) for m in got if m is not None] == [bytes(m.data) for m in sent]
    assert hub.log_closed and hub.logged_frames == len(sent)
    assert hub.log_error is not None
    assert f"cannot write the log {full}: No space left on device" in hub.log_error
    assert "frames missing" in hub.log_error  # how much, at least
    assert hub.pid is not None
    with pytest.raises(ProcessLookupError):
        os.kill(hub.pid, 0)


class _FailingWriter(can.Listener):
    """A writer whose disk fills up at its third frame, and whose close fails too."""

    def __init__(self) -> None:
        self.written = 0

    def on_message_received(self, msg: can.Message) -> None:
        if self.written == 2:
            raise OSError(28, "No space left on device")
        self.written += 1

    def stop(self) -> None:
        raise OSError(28, "No space left on device")


def test_the_guarded_writer_keeps_the_first_error_and_counts_what_it_lost() -> None:
    failing = _FailingWriter()
    guarded = hub_logger.GuardedWriter(failing)
    for msg in frames(5):
        guarded.on_message_received(msg)  # never raises: the feeder is a bus or a thread
    assert failing.written == 2 and guarded.lost == 3
    first = guarded.error
    guarded.stop()
    assert guarded.error is first  # the first error is the one reported


def test_log_writer_reports_a_refused_log_at_the_end_but_lets_ctrl_c_through(
    tmp_path: Path,
) -> None:
    full = tmp_path / "full.log"
    full.symlink_to("/dev/full")
    refused = rf"cannot write the log {re.escape(str(full))}: No space left on device"
    with pytest.raises(OutputError, match=refused), hub_logger.log_writer(full, "x") as writer:
        for msg in frames(2000):
            writer.on_message_received(msg)
    with pytest.raises(KeyboardInterrupt), hub_logger.log_writer(full, "x") as writer:
        for msg in frames(2000):
            writer.on_message_received(msg)
        raise KeyboardInterrupt
