"""The python-can-remote hub: one python-can ``virtual`` channel served over a WebSocket on
127.0.0.1, so nodes in separate processes share a bus where there is no kernel CAN.

Facts about python-can-remote 0.3.0 with python-can 4.6.1, found by trying them and reading their
source (``tests/test_transport.py`` checks all but the timestamps and Nagle):

* **Client keyword arguments.** ``RemoteHub.bus_kwargs`` is ``{"interface": "remote", "channel":
  "ws://127.0.0.1:PORT/"}``. Every other keyword a client passes (``can_filters``,
  ``receive_own_messages``, ...) is sent to the hub, which opens *one bus per client* on its
  virtual channel with those keywords. The hub's own ``-i/-c`` options override the client's.
* **Filters run in the hub.** ``can_filters`` given when the bus is made are applied by the
  client's bus inside the hub, so filtered-out frames never cross the socket. ``RemoteBus``
  overrides ``recv`` itself, so python-can's software filtering never runs on the client:
  ``bus.set_filters()`` after creation has no effect. :func:`open_bus` therefore passes the
  filters to the constructor.
* **No echo by default.** A client does not receive its own frames (the virtual bus's
  ``receive_own_messages=False``), the same as SocketCAN's default. With
  ``receive_own_messages=True`` it does, and an echoed frame is indistinguishable from a received
  one (``is_rx`` is True: the wire format has no such flag).
* **Timestamps** are the hub's ``time.time()`` when its virtual bus passed the frame on, not the
  receiver's.
* **Shutdown.** While the hub runs, ``RemoteBus.shutdown()`` is clean: a WebSocket close
  handshake, about 1-2 ms, and no "was not properly shut down" warning. If the hub has gone first,
  it raises ``OSError`` and leaves the bus marked open, so python-can later logs "RemoteBus was not
  properly shut down" and a ``ResourceWarning`` for the socket; if the hub hangs, it waits forever.
  :func:`shutdown_bus` handles both: use it in the nodes' ``finally``.
* **A vanished hub** makes ``recv`` raise ``can_remote.websocket.WebsocketClosed`` (a plain
  ``Exception``, not a ``can.CanError``) and ``send`` raise ``BrokenPipeError``.
* **Nagle.** The hub sets ``TCP_NODELAY``; the client does not, but on loopback that costs nothing
  measurable (two frames back-to-back then a reply: same latency with and without it).
* **Speed** on this project's 2-CPU machine, two processes through one hub: a frame round trip
  (1000 ping-pongs) takes a median of 0.13-0.25 ms, p99 0.2-0.8 ms, max 2-3 ms; with both CPUs
  busy the median stays ~0.15 ms but p99 reaches ~13 ms and max ~80 ms. One sender to one
  receiver delivers 7,000-15,000 frames/s (3,500/s with both CPUs busy), far above what two
  100 Hz nodes need. Measure it with ``.venv/bin/pytest -m slow -s -k speed
  tests/test_transport.py``.
"""

from __future__ import annotations

import collections
import socket
import sys
import threading
import time
import uuid
import weakref
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any

import can

from busnode.bus import LOOPBACK, _one_line, shutdown_bus
from rda.child import ChildProcess, collect_lines, spawn, terminate
from rda.hub_logger import LINE_PREFIX
from rda_base.errors import StartupError, UsageError

if TYPE_CHECKING:
    from rda.zygote import Zygote


class RemoteHub:
    """python-can-remote's server as a child process: a CAN bus shared over 127.0.0.1.

    ``python -m can_remote -i INTERFACE -c CHANNEL -H 127.0.0.1 -p PORT`` runs in its own process
    group (so a Ctrl-C in the terminal reaches only us, and we stop it in order) and, on Linux,
    is sent SIGTERM by the kernel if this process dies without stopping it.

    Parameters
    ----------
    port
        TCP port; ``None`` picks a free one.
    interface, channel
        The bus the hub serves. The default is a ``virtual`` channel with a name unique to this
        hub, so hubs never see each other's frames.
    startup_timeout_s
        How long the hub gets to accept connections.
    stop_timeout_s
        How long the hub gets to exit after SIGTERM before it is killed.
    python
        The interpreter that runs it (this one by default).
    zygote
        Fork the hub from this :class:`rda.zygote.Zygote` (no interpreter start-up); None, or
        another ``python``: a fresh interpreter.
    log_path
        Have the hub write every frame on its bus to this log itself
        (``python -m rda.hub_logger``, python-can's format by the suffix): no logging client
        needed. Its counts are in :attr:`logged_frames`; after :meth:`stop`, with
        :attr:`log_closed` True and no :attr:`log_error`, the log is complete. ``virtual``
        only.
    log_channel
        The channel name the log records (candump's ``hub0``).
    count_id
        The hub also counts the frames of this arbitration ID (:attr:`logged_counted`; a
        run's SimSync, for its progress).

    Examples
    --------
    ::

        with RemoteHub() as hub:
            bus = open_bus(hub.bus_kwargs, receive_ids=[0x123])
            try:
                ...
            finally:
                shutdown_bus(bus)
    """

    def __init__(
        self,
        *,
        port: int | None = None,
        interface: str = "virtual",
        channel: str | None = None,
        startup_timeout_s: float = 10.0,
        stop_timeout_s: float = 3.0,
        python: str | None = None,
        zygote: Zygote | None = None,
        log_path: Path | None = None,
        log_channel: str = "hub0",
        count_id: int | None = None,
    ) -> None:
        if port is not None and not 0 < port < 65536:
            raise UsageError(f"expected a TCP port in [1, 65535], but got {port}")
        if log_path is not None and interface != "virtual":
            raise UsageError(f"a hub writes its own log only on 'virtual', not {interface!r}")
        self.host = LOOPBACK
        self.requested_port = port
        self.port: int | None = port
        self.interface = interface
        self.channel = channel or f"rda-hub-{uuid.uuid4().hex[:12]}"
        self.startup_timeout_s = startup_timeout_s
        #: with ``log_path``: how long, after SIGTERM, clients still connected get to close
        #: before the hub closes the log; it then has ``stop_timeout_s`` more to exit
        self.drain_timeout_s = 2.0
        self.stop_timeout_s = stop_timeout_s + (self.drain_timeout_s if log_path else 0.0)
        self.python = python or sys.executable
        self.zygote = zygote
        self.log_path = log_path
        self.log_channel = log_channel
        self.count_id = count_id
        #: with ``log_path``: frames the hub has logged, and how many had ``count_id``; final
        #: once :meth:`stop` has returned (the hub reports them as it goes, and last on exit)
        self.logged_frames = 0
        self.logged_counted = 0
        #: whether the hub reported its counts on exit: the log is closed and complete
        self.log_closed = False
        #: why the hub could not write its log (one line; the bus was served anyway), or None
        self.log_error: str | None = None
        #: process id of the hub last started (kept after it stopped, for checks)
        self.pid: int | None = None
        self._proc: ChildProcess | None = None
        self._output: collections.deque[str] = collections.deque(maxlen=40)
        self._reader: threading.Thread | None = None
        self._finalizer: weakref.finalize[Any, Any] | None = None

    @property
    def url(self) -> str:
        """The address clients connect to: ``ws://127.0.0.1:PORT/``."""
        if self.port is None:
            raise StartupError("the remote hub has no port yet: start it first")
        return f"ws://{self.host}:{self.port}/"

    @property
    def bus_kwargs(self) -> dict[str, Any]:
        """Keyword arguments for :func:`can.Bus` / :func:`open_bus` to join this hub's bus."""
        return {"interface": "remote", "channel": self.url}

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def __enter__(self) -> RemoteHub:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def __repr__(self) -> str:
        state = "running" if self.running else "stopped"
        return f"RemoteHub({self.interface}:{self.channel} on {self.host}:{self.port}, {state})"

    def start(self) -> None:
        """Start the hub and wait until it serves clients.

        Raises
        ------
        StartupError
            The hub exited, refused a client, or did not listen in time. It has been stopped;
            the message ends with the tail of its output.
        """
        if self.running:
            raise StartupError(f"{self!r} is already running")
        # A port picked as free may be taken before the hub binds it: then try another.
        attempts = 1 if self.requested_port is not None else 3
        for attempt in range(attempts):
            port = self.requested_port or _free_port(self.host)
            if self.requested_port is not None and _accepts_connections(self.host, port, 0.5):
                raise StartupError(f"remote hub: port {self.host}:{port} is already in use")
            self.port = port
            try:
                self._spawn()
                self._wait_until_serving()
                return
            except StartupError as exc:
                self.stop()
                if attempt + 1 < attempts and "Address already in use" in str(exc):
                    continue
                raise
            except BaseException:  # Ctrl-C or anything else while starting: leave nothing behind
                self.stop()
                raise

    def stop(self) -> None:
        """Stop the hub: SIGTERM, wait ``stop_timeout_s``, then SIGKILL. Idempotent."""
        if self._finalizer is not None:
            self._finalizer()  # runs terminate once
            self._finalizer = None
        if self._reader is not None:
            self._reader.join(timeout=1.0)  # the hub is gone, so its output is at EOF
            self._reader = None
        if self._proc is not None and self._proc.stdout is not None:
            self._proc.stdout.close()
        self._proc = None

    def output_tail(self, lines: int = 3) -> str:
        """The hub's last ``lines`` lines of output, joined into one line."""
        text = [line for line in self._output if line.strip()][-lines:]
        return " | ".join(text)[-600:] or "(no output)"

    def _spawn(self) -> None:
        if self.log_path is None:
            command = [
                self.python, "-m", "can_remote",
                "-i", self.interface, "-c", self.channel,
                "-H", self.host, "-p", str(self.port),
            ]  # fmt: skip
        else:  # the same server, with the log written inside it (rda/hub_logger.py)
            command = [
                self.python, "-m", "rda.hub_logger",
                "--channel", self.channel, "--port", str(self.port),
                "--log", str(self.log_path), "--log-channel", self.log_channel,
                "--drain-timeout", f"{self.drain_timeout_s:g}",
            ]  # fmt: skip
            if self.count_id is not None:
                command += ["--count-id", str(self.count_id)]
        self._output.clear()
        self.logged_frames = self.logged_counted = 0
        self.log_closed = False
        self.log_error = None
        try:
            proc = spawn(command, self.zygote, early=True)  # needs only can_remote
        except OSError as exc:
            raise StartupError(f"remote hub: cannot run {self.python}: {_one_line(exc)}") from exc
        self._proc = proc
        self.pid = proc.pid
        self._finalizer = weakref.finalize(self, terminate, proc, self.stop_timeout_s)
        assert proc.stdout is not None
        self._reader = threading.Thread(
            target=self._collect, args=(proc.stdout,), daemon=True,
            name=f"remote-hub-{proc.pid}-output",
        )  # fmt: skip
        self._reader.start()

    def _collect(self, stream: IO[bytes]) -> None:
        """The hub's output: its log's counts into :attr:`logged_frames`, the rest kept."""
        collect_lines(stream, _CountLines(self))

    def _wait_until_serving(self) -> None:
        assert self._proc is not None and self.port is not None
        deadline_s = time.monotonic() + self.startup_timeout_s
        while not _accepts_connections(self.host, self.port, 0.2):
            status = self._proc.poll()
            if status is not None:
                if self._reader is not None:
                    self._reader.join(timeout=1.0)  # the pipe is at EOF: collect the last words
                raise StartupError(
                    f"remote hub exited with status {status} while starting: {self.output_tail(1)}"
                )
            if time.monotonic() > deadline_s:
                raise StartupError(
                    f"remote hub did not accept connections on {self.host}:{self.port} within "
                    f"{self.startup_timeout_s:g} s: {self.output_tail()}"
                )
            time.sleep(0.005)
        # Listening is not serving: one client proves the hub can open its bus for clients.
        try:
            probe = can.Bus(**self.bus_kwargs, ignore_config=True)
        except Exception as exc:
            message = f"remote hub on {self.url} refused a client: {_one_line(exc)}"
            raise StartupError(message) from exc
        shutdown_bus(probe)


class _CountLines:
    """Where :func:`rda.child.collect_lines` puts a logging hub's lines: counts are parsed,
    every other line kept as the hub's output."""

    def __init__(self, hub: RemoteHub) -> None:
        self._hub = hub

    def append(self, line: str) -> None:
        hub = self._hub
        if line.startswith(f"{LINE_PREFIX} error:"):
            hub.log_error = line[len(f"{LINE_PREFIX} error:") :].strip()
        elif line.startswith(LINE_PREFIX):
            frames, counted, *closed = line[len(LINE_PREFIX) :].split()
            hub.logged_frames, hub.logged_counted = int(frames), int(counted)
            hub.log_closed = closed == ["closed"]
        else:
            hub._output.append(line)


def _free_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


def _accepts_connections(host: str, port: int, timeout_s: float) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False
