"""Opening the CAN bus for a node, python-can's way, and the transports that carry it.

Every node gets the same bus options from python-can's own :func:`can.cli.add_bus_arguments`
(``--interface/--channel/--bitrate/...``). Options left out fall back to python-can's own
configuration: the ``CAN_INTERFACE`` / ``CAN_CHANNEL`` environment variables and its config files
(``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc``). :func:`open_bus` makes the bus, tells
it which IDs the node reads, and turns every failure into one line
(:class:`rda_base.errors.TransportError`).

Three transports carry frames between the vehicle and gateway nodes:

``socketcan``
    A real SocketCAN interface, usually ``vcan0``. Filters run in the kernel. Needs a kernel with
    CAN (:func:`vcan_available`); the project's own machines have none.
``remote``
    python-can-remote: a hub process (:class:`rda.remote_hub.RemoteHub`) serves one python-can
    ``virtual`` channel over a WebSocket on 127.0.0.1, and every node is a
    ``can.Bus(interface="remote", channel="ws://127.0.0.1:PORT/")`` client. Works between
    processes on any machine.
``virtual``
    python-can's in-process virtual bus: only for nodes in one process (tests, offline runs).

:func:`choose_transport` picks ``socketcan`` when a usable ``vcan0`` exists, else ``remote``.

The remote hub, and what was found out about python-can-remote, are in :mod:`rda.remote_hub`.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import socket
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, get_args

import can
import can.cli
from can.exceptions import CanInterfaceNotImplementedError

from rda_base.errors import TransportError

__all__ = [
    "LOOPBACK",
    "RECEIVE_BUFFER_BYTES",
    "Transport",
    "TransportRequest",
    "add_bus_arguments",
    "choose_transport",
    "enlarge_receive_buffer",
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
        raise TransportError(
            f"expected receive_ids to be a non-empty sequence of CAN IDs (or None for every "
            f"frame), but got {receive_ids!r}"
        )
    filters: list[can.typechecking.CanFilter] = []
    for can_id in sorted(set(receive_ids)):
        if isinstance(can_id, bool) or not isinstance(can_id, int):
            raise TransportError(f"expected integer CAN IDs, but got {can_id!r}")
        if not 0 <= can_id <= _EXTENDED_ID_MASK:
            raise TransportError(f"expected CAN IDs in [0, 0x1FFFFFFF], but got {can_id:#x}")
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
    TransportError
        One line, when the bus cannot be opened: unknown interface, no configuration, missing
        channel, no such SocketCAN channel, nothing listening at a remote address, ...
    """
    extra: dict[str, Any] = {}
    if receive_ids is not None:
        extra["can_filters"] = receive_filters(receive_ids)
    interface, channel = _resolve_interface(config, prefix)
    _check_bitrates(config, prefix)
    if interface == "socketcan":
        problem = _socketcan_problem(None if channel is None else str(channel))
        if problem is not None:
            raise TransportError(f"cannot open CAN bus: {problem}")
    try:
        if isinstance(config, argparse.Namespace):
            bus = can.cli.create_bus_from_namespace(config, prefix=prefix, **extra)
        else:
            bus = can.Bus(**{**config, **extra})
    except argparse.ArgumentError as exc:  # create_bus_from_namespace wraps the real error
        cause = exc.__cause__ if isinstance(exc.__cause__, Exception) else exc
        raise TransportError(_describe_failure(cause, interface, channel)) from cause
    except Exception as exc:  # the configuration boundary: every failure becomes one line
        raise TransportError(_describe_failure(exc, interface, channel)) from exc
    if interface == "socketcan":
        enlarge_receive_buffer(getattr(bus, "socket", None))
    return bus


def _check_bitrates(config: argparse.Namespace | Mapping[str, Any], prefix: str | None) -> None:
    """``-b/--bitrate`` and ``--data-bitrate``, when given, are positive: python-can takes
    ``-b -5`` without a word (the virtual and SocketCAN buses ignore it)."""
    for name in ("bitrate", "data_bitrate"):
        key = f"{prefix}_{name}" if prefix else name
        value = getattr(config, key, None) if isinstance(config, argparse.Namespace) else (
            config.get(name)
        )
        if value is not None and not (isinstance(value, int) and value > 0):
            option = "--" + (f"{prefix}-" if prefix else "") + name.replace("_", "-")
            raise TransportError(f"expected {option} a positive bit rate [bit/s], but got {value}")


#: a SocketCAN node's receive queue [bytes]: some 5000 frames, so that a node descheduled for
#: seconds (a loaded host, the HIL tier's emulated guest) loses nothing in the kernel, where
#: the default (net.core.rmem_default, ~200 frames) overflows in about a second of 200 frames/s
RECEIVE_BUFFER_BYTES = 4 << 20
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)  # Linux; beyond rmem_max, as root


def enlarge_receive_buffer(sock: socket.socket | None, size: int = RECEIVE_BUFFER_BYTES) -> int:
    """Ask for a receive queue of ``size`` bytes on ``sock`` (``candump -r`` does the same):
    forced when allowed (root), else up to the system's ``rmem_max``. Best effort: a socket
    that refuses keeps its queue. Returns the size the kernel granted (0 without a socket)."""
    if sock is None:
        return 0
    for option in (_SO_RCVBUFFORCE, socket.SO_RCVBUF):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, option, size)
            break
    try:
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return 0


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
        raise TransportError(f"cannot open CAN bus: {_one_line(exc)}") from exc
    except Exception as exc:
        raise TransportError(f"cannot open CAN bus: bad configuration: {_one_line(exc)}") from exc
    return str(resolved["interface"]), resolved.get("channel")


def _check_interface_name(interface: object) -> None:
    if interface is None or interface == "None":
        raise TransportError(
            "cannot open CAN bus: no interface given; pass --interface and --channel, set "
            "CAN_INTERFACE and CAN_CHANNEL, or write a python-can config file (~/.canrc)"
        )
    if interface not in can.VALID_INTERFACES:
        rest = sorted(can.VALID_INTERFACES - set(_OUR_INTERFACES))
        expected = ", ".join([*(i for i in _OUR_INTERFACES if i in can.VALID_INTERFACES), *rest])
        raise TransportError(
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
    An explicit ``"socketcan"`` that cannot work here is a :class:`TransportError` saying why.
    """
    if requested not in get_args(TransportRequest):
        expected = ", ".join(get_args(TransportRequest))
        raise TransportError(f"expected a transport in [{expected}], but got {requested!r}")
    if requested == "auto":
        return "socketcan" if vcan_available(channel) else "remote"
    if requested == "socketcan":
        problem = _socketcan_problem(channel)
        if problem is not None:
            raise TransportError(f"transport 'socketcan' cannot be used: {problem}")
    return requested


# --- the python-can-remote hub -------------------------------------------------------------
