"""python-can-remote's hub with the run's log written inside it.

``python -m rda.hub_logger --channel CH --port P --log PATH`` serves the bus exactly as
``python -m can_remote -i virtual -c CH -H 127.0.0.1 -p P`` does (it runs python-can-remote's
own :class:`can_remote.server.RemoteServer`, unchanged), and also joins the hub's ``virtual``
channel itself, writing every frame to ``PATH`` with python-can's :class:`can.Logger`.

Why: a logger that joins as a client costs the hub a relay thread, a WebSocket write and a
wake-up for every frame of the run. fig10 in lock step ran at 8.1-8.9× real time with one,
9.0-10.4× with the log written here, and 11.3-13.0× with no log at all (alternating runs;
the README's Performance). Inside the hub, the log is one more receiver of the ``virtual``
channel, drained every :data:`POLL_S` rather than woken for each frame.
The frames, their order and their timestamps are the ones a client would log: the hub's
``virtual`` channel hands every participant the same copy, stamped once when it was sent.

Lines on stdout, for :class:`rda.remote_hub.RemoteHub`:

``rda-hub-log: FRAMES COUNTED``
    every :data:`REPORT_S` while frames arrive: the frames logged so far, and how many of them
    had the ID of ``--count-id`` (the run's SimSync: its simulated time);
``rda-hub-log: FRAMES COUNTED closed``
    last, once the log is closed: the whole log;
``rda-hub-log: error: MESSAGE``
    right before it, when the log could not be written (the hub served the bus anyway).

SIGTERM (or SIGINT) ends it: it stops accepting clients, waits until every client that was
connected has gone (each one's frames are then all on the channel, since a client's frames
reach the hub before its close does), up to ``--drain-timeout``, logs what is queued, closes
the log and exits 0.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any, Final

import can

from busnode.bus import LOOPBACK
from busnode.cli import stop_on_signals
from rda_base.errors import OutputError

__all__ = [
    "LINE_PREFIX", "POLL_S", "REPORT_S", "GuardedWriter", "ProgressListener", "count_line",
    "log_writer", "main", "serve",
]

POLL_S: Final = 0.02  #: how often the log drains the channel [s]
REPORT_S: Final = 0.25  #: how often the counts are printed while frames arrive [s]
LINE_PREFIX: Final = "rda-hub-log:"
#: how often the server's accept loop looks whether it is to stop: what a stop waits for it
SHUTDOWN_POLL_S: Final = 0.01
#: the longest wait for a buffered writer (python-can's SqliteWriter) to take its queue [s]
DRAIN_TIMEOUT_S: Final = 30.0


class ProgressListener(can.Listener):
    """Counts frames, and reports simulated time from the SimSync frames (or wall time)."""

    def __init__(self, sync_id: int | None, report: Callable[[int], None] | None) -> None:
        self.sync_id = sync_id
        self.report = report
        self.frames = 0
        self.sync_frames = 0
        self._last_report = time.monotonic()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        if msg.arbitration_id == self.sync_id:
            self.sync_frames += 1
        self.report_count(self.sync_frames)

    def report_count(self, sync_frames: int) -> None:
        """Report ``sync_frames`` SimSyncs (counted here or by a logging hub), once a second."""
        now = time.monotonic()
        if self.report is not None and now - self._last_report >= 1.0:
            self._last_report = now
            self.report(sync_frames)


def count_line(counts: ProgressListener, closed: bool = False) -> str:
    """The line that reports the log's counts (:class:`rda.remote_hub.RemoteHub` reads it)."""
    return f"{LINE_PREFIX} {counts.frames} {counts.sync_frames}" + (" closed" if closed else "")


def _drain(bus: can.BusABC, writer: can.Listener, counts: ProgressListener) -> None:
    """Log and count every frame queued on ``bus``."""
    while (msg := bus.recv(timeout=0.0)) is not None:
        writer.on_message_received(msg)
        counts.on_message_received(msg)


def _receiving(server: Any) -> int:
    """Clients whose frames may still come: python-can-remote's protocol object of each is
    in ``server.clients`` and ``running`` until its receive loop has read the close."""
    return sum(1 for protocol in list(server.clients) if getattr(protocol, "running", False))


class GuardedWriter(can.Listener):
    """python-can's writer for one log, which never raises while frames arrive: the first
    ``OSError`` (a full disk, a failing file system) is kept in :attr:`error`, and the frames
    from it on are counted in :attr:`lost` instead. Whoever feeds it (a bus's send, a
    notifier's thread, the hub's drain) goes on; :func:`log_writer` reports the error at the
    end.

    Every frame is written under the log's own channel name (``log_writer``'s ``channel``:
    ``virtual0``, ``hub0``, ``vcan0``), never the bus's: a ``virtual`` bus stamps its internal
    one (``rda-run-1a2b3c4d``) on what it delivers."""

    def __init__(self, writer: can.Listener) -> None:
        self.writer = writer
        self.error: OSError | None = None
        self.lost = 0  #: frames not written once the error came
        self._stopped = False

    def on_message_received(self, msg: can.Message) -> None:
        msg.channel = None  # the writer's own channel name
        if self.error is None:
            try:
                self.writer.on_message_received(msg)
                return
            except OSError as exc:
                self.error = exc
        self.lost += 1

    def stop(self) -> None:
        """Stop the writer, once: a ``can.Notifier`` stops its listeners itself, and the log's
        owner stops it again (python-can's BLF writer raised on a second stop)."""
        if self._stopped:
            return
        self._stopped = True
        self._drain()
        try:
            self.writer.stop()
        except OSError as exc:  # the last of the buffer, flushed on close
            self.error = self.error or exc

    def _drain(self, timeout_s: float = DRAIN_TIMEOUT_S) -> None:
        """Wait until a buffered writer's own thread has taken every frame from its queue.

        python-can's SqliteWriter (``.db``) is a ``can.BufferedReader``: its thread takes the
        frames from a queue and writes them in batches, and once stopped it writes one more
        batch and ends. Stopped with frames still queued (a one-thread lock step keeps that
        thread from running), it lost them: 86 of 587 in a 1-s run, 2026-12-24.
        """
        if not isinstance(self.writer, can.BufferedReader):
            return
        deadline = time.monotonic() + timeout_s
        while not self.writer.buffer.empty() and time.monotonic() < deadline:
            time.sleep(0.005)


def _describe_log_error(log_path: Path, writer: GuardedWriter) -> str:
    """One line for a log that could not be written."""
    exc = writer.error
    reason = (exc.strerror or str(exc) or type(exc).__name__) if exc else "unknown"
    missing = f" (at least {writer.lost} frames missing)" if writer.lost else ""
    return f"cannot write the log {log_path}: {reason}; it is incomplete{missing}"


@contextlib.contextmanager
def log_writer(log_path: Path, channel: str) -> Iterator[GuardedWriter]:
    """python-can's writer for ``log_path`` (the format by its suffix), stopped at the end.

    Raises :class:`OutputError` at the end when the log could not be written, unless
    another exception (Ctrl-C) is already on its way.
    """
    log_path.parent.mkdir(parents=True, exist_ok=True)
    if log_path.suffix.lower() == ".db" and log_path.is_file():
        # python-can's SqliteWriter adds to a database that exists; every other writer
        # starts the file afresh, and so does a run's log
        log_path.unlink()
    kwargs = {"channel": channel} if log_path.suffix == ".log" else {}
    writer = GuardedWriter(can.Logger(str(log_path), **kwargs))
    try:
        yield writer
    except BaseException:
        writer.stop()
        raise
    writer.stop()
    if writer.error is not None:
        raise OutputError(_describe_log_error(log_path, writer))


def serve(
    channel: str,
    port: int,
    log_path: Path,
    log_channel: str,
    count_id: int | None,
    drain_timeout_s: float,
    interface: str = "virtual",
) -> int:
    """Serve the hub and log it until SIGTERM/SIGINT; the exit status.

    A log that cannot be written (a full disk) does not stop the hub: the bus goes on, and
    at the end ``rda-hub-log: error: ...`` says what happened, before the closing counts.
    """
    from can_remote.server import RemoteServer

    stop = threading.Event()
    counts = ProgressListener(count_id, None)
    # The log's receiver joins the channel before any client can, so it misses nothing.
    log_bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False)
    try:
        with (
            stop_on_signals(stop, (signal.SIGTERM, signal.SIGINT)),
            log_writer(log_path, log_channel) as writer,
        ):
            server = RemoteServer(LOOPBACK, port, channel=channel, bustype=interface)
            thread = threading.Thread(
                target=server.serve_forever, args=(SHUTDOWN_POLL_S,), name="hub", daemon=True
            )
            thread.start()
            reported = (0, 0)
            next_report_s = 0.0
            while not stop.is_set():
                _drain(log_bus, writer, counts)
                now_s = time.monotonic()
                if (counts.frames, counts.sync_frames) != reported and now_s >= next_report_s:
                    reported = (counts.frames, counts.sync_frames)
                    next_report_s = now_s + REPORT_S
                    print(count_line(counts), flush=True)
                stop.wait(POLL_S)
            server.shutdown()  # no new clients; those connected go on until they close
            thread.join()
            deadline_s = time.monotonic() + drain_timeout_s
            while _receiving(server) and time.monotonic() < deadline_s:
                _drain(log_bus, writer, counts)
                time.sleep(POLL_S)
            _drain(log_bus, writer, counts)
            server.server_close()
    except OutputError as exc:
        print(f"{LINE_PREFIX} error: {exc}", flush=True)
        status = 1
    else:
        status = 0
    finally:
        log_bus.shutdown()
    print(count_line(counts, closed=True), flush=True)
    return status


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m rda.hub_logger",
        description="python-can-remote's hub on 127.0.0.1, which also writes every frame on "
        "its bus to a log (python-can's formats, by the file's suffix).",
    )
    parser.add_argument("--channel", required=True, help="the hub's virtual channel")
    parser.add_argument("--port", type=int, required=True, help="TCP port on 127.0.0.1")
    parser.add_argument("--log", type=Path, required=True, metavar="PATH")
    parser.add_argument(
        "--log-channel", default="hub0", help="channel name the log records (default hub0)"
    )
    parser.add_argument(
        "--count-id", type=lambda s: int(s, 0), default=None, metavar="ID",
        help="also count the frames with this arbitration ID (the run's SimSync)",
    )  # fmt: skip
    parser.add_argument(
        "--drain-timeout", type=float, default=2.0, metavar="S",
        help="after SIGTERM, how long connected clients get to close (default 2 s)",
    )  # fmt: skip
    args = parser.parse_args(argv)
    try:
        return serve(
            args.channel, args.port, args.log, args.log_channel, args.count_id,
            args.drain_timeout,
        )  # fmt: skip
    except OSError as exc:  # the port taken, the log not writable
        print(f"rda hub: error: {exc}", file=sys.stderr, flush=True)
        return 2


if __name__ == "__main__":
    sys.exit(main())
