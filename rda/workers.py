"""Where ``rda campaign`` and ``rda replay`` run their work: the one way both reach a Dask
cluster (``--scheduler ADDRESS``), the one error for a cluster lost while they run, and local
worker processes that end with their parent.

An address is checked before anything is dialled (Dask's own parser, then the port's range),
so a typing error is a usage error of one line, not Dask's traceback. Only ``tcp://`` (Dask's
default scheme, also when none is written) is taken: ``tls://`` needs certificates, which
``--scheduler`` has no way to pass, and ``inproc://`` reaches only a cluster in this very
process.
"""

from __future__ import annotations

import logging
import signal
from typing import TYPE_CHECKING, Final

from rda_base.errors import TransportError, UsageError, WorkerLostError

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "CONNECT_TIMEOUT_S",
    "check_address",
    "connect",
    "die_with_parent",
    "lost",
    "lost_errors",
    "lost_locally",
]

#: how long connecting to a scheduler may take before it counts as unreachable [s, wall]
CONNECT_TIMEOUT_S: Final = 10
_EXAMPLE: Final = "tcp://HOST:PORT, e.g. tcp://127.0.0.1:8786"


def check_address(address: str) -> None:
    """UsageError unless ``address`` is a scheduler address this command can dial."""
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, location = parse_address(address)
        _, port = parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise UsageError(f"--scheduler: expected {_EXAMPLE}, got {address!r} ({exc})") from None
    if scheme != "tcp":
        raise UsageError(
            f"--scheduler: expected a tcp:// address ({_EXAMPLE}), got {scheme}:// in {address!r}"
        )
    if not 1 <= int(port) <= 65535:
        raise UsageError(f"--scheduler: expected a port in 1..65535, got {port} in {address!r}")


def connect(address: str) -> Client:
    """A Dask client of the scheduler at ``address``.

    Raises
    ------
    UsageError
        ``distributed`` is not installed, or ``address`` is not one (:func:`check_address`).
    TransportError
        Nothing answers there within :data:`CONNECT_TIMEOUT_S`.
    """
    try:
        from distributed import Client
    except ImportError:
        raise UsageError(
            "--scheduler needs Dask distributed: pip install 'rda-gateway[scale]'"
        ) from None
    check_address(address)
    try:
        return Client(address, timeout=CONNECT_TIMEOUT_S)  # type: ignore[no-untyped-call]
    except (OSError, TimeoutError) as exc:
        raise TransportError(f"cannot reach the Dask scheduler at {address}: {exc}") from None


def lost(address: str, exc: BaseException) -> WorkerLostError:
    """The error for a task that did not come back because the cluster went away (its
    scheduler stopped, the connection dropped). A task's own exception is not this: it is
    the code's, and keeps its traceback."""
    # The client goes on trying to reconnect in its own thread, and logs each failure with
    # a traceback as it is closed; the error below says it in one line instead.
    logging.getLogger("distributed.client").setLevel(logging.CRITICAL)
    detail = " ".join(str(exc).split()) or type(exc).__name__  # Dask's has several lines
    return WorkerLostError(f"lost the Dask scheduler at {address} while it ran: {detail}")


def lost_locally(exc: BaseException) -> WorkerLostError:
    """The error for a task whose local worker process ended while it ran (killed, or out of
    memory): ``ProcessPoolExecutor``'s ``BrokenProcessPool``."""
    return WorkerLostError(f"a local worker process ended while it ran (killed?): {exc}")


def lost_errors() -> tuple[type[BaseException], ...]:
    """What a task's ``result()`` raises when the cluster, not the task, failed."""
    from concurrent.futures import CancelledError

    return (CancelledError, OSError, TimeoutError)  # Dask's CommClosedError is an OSError


def die_with_parent(parent_pid: int) -> None:
    """In a worker process: be killed when ``parent_pid`` dies, however it dies.

    A ``ProcessPoolExecutor``'s workers wait on a pipe whose writing end they hold too, so
    they never see its end: a parent killed by SIGTERM or SIGKILL left them running for good.
    Linux's ``PR_SET_PDEATHSIG`` (:func:`rda.child.parent_death_signal`, as the node
    processes have it) has the kernel send SIGKILL instead. Elsewhere it does nothing.
    """
    from rda.child import parent_death_signal

    hook = parent_death_signal(parent_pid, signal.SIGKILL)
    if hook is not None:
        hook()
