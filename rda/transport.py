"""Opening the CAN bus for a node, python-can's way, and the transports that carry it.

Every node gets the same bus options from python-can's own :func:`can.cli.add_bus_arguments`
(``--interface/--channel/--bitrate/...``). Options left out fall back to python-can's own
configuration: the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` environment variables and its config files
(``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``). :func:`open_bus` makes the bus, tells
it which IDs the node reads, and turns every failure into one line (:class:`rda.errors.UsageError`).

Three transports carry frames between the vehicle and gateway nodes:

``socketcan``
    A real SocketCAN interface, usually ``vcan0``. Filters run in the kernel. Needs a kernel with
    CAN (:func:`vcan_available`); the project's own machines have none.
``remote``
    python-can-remote: a hub process (:class:`RemoteHub`) serves one python-can ``virtual`` channel
    over a WebSocket on 127.0.0.1, and every node is a ``can.Bus(interface="remote",
    channel="ws://127.0.0.1:PORT/")`` client. Works between processes on any machine.
``virtual``
    python-can's in-process virtual bus: only for nodes in one process (tests, offline runs).

:func:`choose_transport` picks ``socketcan`` when a usable ``vcan0`` exists, else ``remote``.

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

import argparse
import collections
import contextlib
import re
import socket
import subprocess
import sys
import threading
import time
import uuid
import weakref
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, get_args

import can
import can.cli
from can.exceptions import CanInterfaceNotImplementedError

from rda.child import collect_lines, spawn, terminate
from rda.errors import StartupError, UsageError

__all__ = [
    "LOOPBACK",
    "RemoteHub",
    "Transport",
    "TransportRequest",
    "add_bus_arguments",
    "choose_transport",
    "open_bus",
    "receive_filters",
    "shutdown_bus",
    "vcan_available",
]

Transport = Literal["socketcan", "remote", "virtual"]
TransportRequest = Literal["auto", "socketcan", "remote", "virtual"]

#: every socket this module opens or serves stays on this address
LOOPBACK = "127.0.0.1"

_STANDARD_ID_MASK = 0x7FF
_EXTENDED_ID_MASK = 0x1FFFFFFF
#: the interfaces this project uses, listed first in error messages
_OUR_INTERFACES = ("socketcan", "virtual", "remote")


# --- opening a bus -------------------------------------------------------------------------


def add_bus_arguments(
    parser: argparse.ArgumentParser, *, prefix: str | None = None, group_title: str | None = None
) -> None:
    """Add python-can's standard bus options to ``parser``.

    These are :func:`can.cli.add_bus_arguments`'s ``-i/--interface``, ``-c/--channel``,
    ``-b/--bitrate``, ``--fd``, ``--data-bitrate``, ``--timing`` and ``--bus-kwargs`` (with
    ``prefix``: ``--PREFIX-interface`` and so on). An option left out is not set in the
    namespace at all, so python-can's configuration fills it in when :func:`open_bus` runs.
    """
    can.cli.add_bus_arguments(parser, filter_arg=False, prefix=prefix, group_title=group_title)


def receive_filters(receive_ids: Sequence[int]) -> list[can.typechecking.CanFilter]:
    """Exact-match ``can_filters`` for ``receive_ids``.

    An ID up to 0x7FF is taken as a standard (11-bit) frame ID, a larger one as extended (29-bit).
    Each filter matches that one ID in that one format.

    >>> receive_filters([0x123, 0x18FF0001])  # doctest: +NORMALIZE_WHITESPACE
    [{'can_id': 291, 'can_mask': 2047, 'extended': False},
     {'can_id': 419364865, 'can_mask': 536870911, 'extended': True}]
    """
    if isinstance(receive_ids, str | bytes) or len(receive_ids) == 0:
        raise UsageError(
            f"expected receive_ids to be a non-empty sequence of CAN IDs (or None for every "
            f"frame), but got {receive_ids!r}"
        )
    filters: list[can.typechecking.CanFilter] = []
    for can_id in sorted(set(receive_ids)):
        if isinstance(can_id, bool) or not isinstance(can_id, int):
            raise UsageError(f"expected integer CAN IDs, but got {can_id!r}")
        if not 0 <= can_id <= _EXTENDED_ID_MASK:
            raise UsageError(f"expected CAN IDs in [0, 0x1FFFFFFF], but got {can_id:#x}")
        extended = can_id > _STANDARD_ID_MASK
        mask = _EXTENDED_ID_MASK if extended else _STANDARD_ID_MASK
        filters.append({"can_id": can_id, "can_mask": mask, "extended": extended})
    return filters


def open_bus(
    config: argparse.Namespace | Mapping[str, Any],
    receive_ids: Sequence[int] | None = None,
    *,
    prefix: str | None = None,
) -> can.BusABC:
    """Open the CAN bus a node talks on.

    Parameters
    ----------
    config
        Either the namespace parsed with :func:`add_bus_arguments` (given to
        :func:`can.cli.create_bus_from_namespace`), or keyword arguments for :func:`can.Bus`
        (e.g. :attr:`RemoteHub.bus_kwargs`). What they leave out comes from python-can's
        configuration (``CAN_INTERFACE``, ``CAN_CHANNEL``, config files).
    receive_ids
        The frame IDs the node reads. The bus is opened with exact-match filters for them
        (:func:`receive_filters`): in the kernel on SocketCAN, in the hub on ``remote``, in
        python-can's software on ``virtual``. ``None`` receives every frame.
    prefix
        The ``prefix`` given to :func:`add_bus_arguments`, for a namespace with several buses.

    Returns
    -------
    can.BusABC
        The open bus. The caller shuts it down (:func:`shutdown_bus`).

    Raises
    ------
    UsageError
        One line, when the bus cannot be opened: unknown interface, no configuration, missing
        channel, no such SocketCAN channel, nothing listening at a remote address, ...
    """
    extra: dict[str, Any] = {}
    if receive_ids is not None:
        extra["can_filters"] = receive_filters(receive_ids)
    interface, channel = _resolve_interface(config, prefix)
    if interface == "socketcan":
        problem = _socketcan_problem(None if channel is None else str(channel))
        if problem is not None:
            raise UsageError(f"cannot open CAN bus: {problem}")
    try:
        if isinstance(config, argparse.Namespace):
            return can.cli.create_bus_from_namespace(config, prefix=prefix, **extra)
        return can.Bus(**{**config, **extra})
    except argparse.ArgumentError as exc:  # create_bus_from_namespace wraps the real error
        cause = exc.__cause__ if isinstance(exc.__cause__, Exception) else exc
        raise UsageError(_describe_failure(cause, interface, channel)) from cause
    except Exception as exc:  # the configuration boundary: every failure becomes one line
        raise UsageError(_describe_failure(exc, interface, channel)) from exc


def shutdown_bus(bus: can.BusABC, timeout_s: float = 2.0) -> None:
    """Shut ``bus`` down; for a ``remote`` bus, also when its hub is gone or hung.

    python-can-remote's own ``shutdown()`` raises if the hub has already gone (and leaves the bus
    marked open) and waits forever if the hub hangs; here the close handshake gets ``timeout_s``
    and the socket is closed whatever happens. Shutting down twice is harmless.
    """
    if not type(bus).__module__.startswith("can_remote."):
        bus.shutdown()
        return
    if getattr(bus, "_is_shutdown", False):
        return
    from can_remote.websocket import WebsocketClosed

    protocol = bus.remote_protocol  # type: ignore[attr-defined]
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    deadline_s = time.monotonic() + timeout_s
    try:
        sock.settimeout(timeout_s)  # a hung hub with a full send buffer must not block close()
        protocol.close()  # our half of the WebSocket close handshake
        while (left_s := deadline_s - time.monotonic()) > 0:
            try:
                protocol.recv(min(left_s, 0.5))  # drain frames in flight until the hub's close
            except WebsocketClosed:
                break
            except can.CanError:
                continue
    except OSError:
        pass  # the hub is already gone: nothing to hand-shake with
    finally:
        with contextlib.suppress(OSError):
            sock.close()
        can.BusABC.shutdown(bus)


def _resolve_interface(
    config: argparse.Namespace | Mapping[str, Any], prefix: str | None
) -> tuple[str, Any]:
    """The interface and channel python-can will use, with its configuration applied."""
    given: dict[str, Any]
    context: str | None = None
    if isinstance(config, argparse.Namespace):
        keys = {key: f"{prefix}_{key}" if prefix else key for key in ("interface", "channel")}
        given = {key: getattr(config, name) for key, name in keys.items() if name in config}
    else:
        given = {key: config[key] for key in ("interface", "channel") if key in config}
        if "bustype" in config and "interface" not in given:  # python-can's old spelling
            given["interface"] = config["bustype"]
        context = config.get("config_context", config.get("context"))
        if config.get("ignore_config"):
            given.setdefault("interface", None)
            given.setdefault("channel", None)
            _check_interface_name(given["interface"])
            return given["interface"], given["channel"]
    try:
        resolved = can.util.load_config(config=given, context=context)
    except CanInterfaceNotImplementedError as exc:
        match = re.search(r'Unknown interface type "(.*)"', str(exc))
        _check_interface_name(given.get("interface", match.group(1) if match else None))
        raise UsageError(f"cannot open CAN bus: {_one_line(exc)}") from exc
    except Exception as exc:
        raise UsageError(f"cannot open CAN bus: bad configuration: {_one_line(exc)}") from exc
    return str(resolved["interface"]), resolved.get("channel")


def _check_interface_name(interface: object) -> None:
    if interface is None or interface == "None":
        raise UsageError(
            "cannot open CAN bus: no interface given; pass --interface and --channel, set "
            "CAN_INTERFACE and CAN_CHANNEL, or write a python-can config file (~/.canrc)"
        )
    if interface not in can.VALID_INTERFACES:
        rest = sorted(can.VALID_INTERFACES - set(_OUR_INTERFACES))
        expected = ", ".join([*(i for i in _OUR_INTERFACES if i in can.VALID_INTERFACES), *rest])
        raise UsageError(
            f"cannot open CAN bus: interface {interface!r} is unknown; expected one of: {expected}"
        )


def _describe_failure(exc: BaseException, interface: str, channel: Any) -> str:
    where = f"interface {interface!r}" + ("" if channel is None else f", channel {channel!r}")
    if channel is None and isinstance(exc, TypeError) and "channel" in str(exc):
        hint = " (e.g. ws://127.0.0.1:54701/)" if interface == "remote" else ""
        return (
            f"cannot open CAN bus: interface {interface!r} needs a channel{hint}; "
            f"pass --channel or set CAN_CHANNEL"
        )
    if isinstance(exc, ConnectionRefusedError) and interface == "remote":
        return f"cannot open CAN bus: nothing is listening at {channel} (is the hub running?)"
    if isinstance(exc, CanInterfaceNotImplementedError):
        return f"cannot open CAN bus: {where} cannot be loaded: {_one_line(exc)}"
    if isinstance(exc, OSError) and exc.strerror:
        return f"cannot open CAN bus: {where}: {exc.strerror}"
    return f"cannot open CAN bus: {where}: {type(exc).__name__}: {_one_line(exc)}"


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text[:300] if text else type(exc).__name__


# --- SocketCAN -------------------------------------------------------------------------------

_IFF_UP = 0x1
_ARPHRD_CAN = 280
_SYS_CLASS_NET = Path("/sys/class/net")


def vcan_available(channel: str = "vcan0") -> bool:
    """Whether SocketCAN ``channel`` exists, is up and can be opened (an AF_CAN raw socket).

    False, without raising, on a kernel without CAN support.
    """
    return _socketcan_problem(channel) is None


def _socketcan_problem(channel: str | None, sys_class_net: Path = _SYS_CLASS_NET) -> str | None:
    """Why SocketCAN ``channel`` cannot be used here, in one line; None when it can."""
    problem = _af_can_problem()
    if problem is not None:
        return problem
    if not channel:
        return "interface 'socketcan' needs a channel (e.g. --channel vcan0)"
    if "/" in channel or channel in (".", "..") or len(channel) > 15:
        return f"{channel!r} is not a network interface name"
    device = sys_class_net / channel
    create = f"ip link add dev {channel} type vcan && ip link set up {channel}"
    if not device.exists():
        return f"socketcan channel {channel!r} is not present (create it: {create})"
    try:
        if int((device / "type").read_text().strip()) != _ARPHRD_CAN:
            return f"network interface {channel!r} is not a CAN interface"
        if not int((device / "flags").read_text().strip(), 16) & _IFF_UP:
            return f"socketcan channel {channel!r} is down (bring it up: ip link set up {channel})"
    except (OSError, ValueError) as exc:
        return f"socketcan channel {channel!r} cannot be inspected: {_one_line(exc)}"
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except OSError as exc:
        return f"socketcan channel {channel!r} cannot be opened: {exc.strerror or exc}"
    return None


def _af_can_problem() -> str | None:
    """Why no AF_CAN raw socket can be opened here; None when one can."""
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return "socketcan is not available: this Python has no AF_CAN support"
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except OSError as exc:
        return (
            f"socketcan is not available: this machine's kernel has no CAN support "
            f"({exc.strerror or exc}); use the remote transport instead"
        )
    return None


def choose_transport(requested: TransportRequest, channel: str = "vcan0") -> Transport:
    """Resolve the transport to use.

    ``"auto"`` is ``"socketcan"`` when :func:`vcan_available` (``channel``), else ``"remote"``.
    An explicit ``"socketcan"`` that cannot work here is a :class:`UsageError` saying why.
    """
    if requested not in get_args(TransportRequest):
        expected = ", ".join(get_args(TransportRequest))
        raise UsageError(f"expected a transport in [{expected}], but got {requested!r}")
    if requested == "auto":
        return "socketcan" if vcan_available(channel) else "remote"
    if requested == "socketcan":
        problem = _socketcan_problem(channel)
        if problem is not None:
            raise UsageError(f"transport 'socketcan' cannot be used: {problem}")
    return requested


# --- the python-can-remote hub -------------------------------------------------------------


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
    ) -> None:
        if port is not None and not 0 < port < 65536:
            raise UsageError(f"expected a TCP port in [1, 65535], but got {port}")
        self.host = LOOPBACK
        self.requested_port = port
        self.port: int | None = port
        self.interface = interface
        self.channel = channel or f"rda-hub-{uuid.uuid4().hex[:12]}"
        self.startup_timeout_s = startup_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.python = python or sys.executable
        #: process id of the hub last started (kept after it stopped, for checks)
        self.pid: int | None = None
        self._proc: subprocess.Popen[bytes] | None = None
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
        command = [
            self.python, "-m", "can_remote",
            "-i", self.interface, "-c", self.channel,
            "-H", self.host, "-p", str(self.port),
        ]  # fmt: skip
        self._output.clear()
        try:
            proc = spawn(command)
        except OSError as exc:
            raise StartupError(f"remote hub: cannot run {self.python}: {_one_line(exc)}") from exc
        self._proc = proc
        self.pid = proc.pid
        self._finalizer = weakref.finalize(self, terminate, proc, self.stop_timeout_s)
        assert proc.stdout is not None
        self._reader = threading.Thread(
            target=collect_lines, args=(proc.stdout, self._output), daemon=True,
            name=f"remote-hub-{proc.pid}-output",
        )  # fmt: skip
        self._reader.start()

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
            time.sleep(0.05)
        # Listening is not serving: one client proves the hub can open its bus for clients.
        try:
            probe = can.Bus(**self.bus_kwargs, ignore_config=True)
        except Exception as exc:
            message = f"remote hub on {self.url} refused a client: {_one_line(exc)}"
            raise StartupError(message) from exc
        shutdown_bus(probe)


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
