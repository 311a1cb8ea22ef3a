"""Where ``rda campaign``, ``rda replay`` and ``rda design`` run their work: the one way the
first two reach a Dask cluster (``--scheduler ADDRESS``), the one error for a worker lost
while they run, local worker processes that end with their parent, and an ordered map over
them (:func:`local_map`).

An address is checked before anything is dialled (Dask's own parser, then the port's range),
so a typing error is a usage error of one line, not Dask's traceback. Only ``tcp://`` (Dask's
default scheme, also when none is written) is taken: ``tls://`` needs certificates, which
``--scheduler`` has no way to pass, and ``inproc://`` reaches only a cluster in this very
process.
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any, Final

from rda_base.errors import TransportError, UsageError, WorkerLostError

if TYPE_CHECKING:
    from distributed import Client

__all__ = [
    "CONNECT_TIMEOUT_S",
    "check_address",
    "connect",
    "die_with_parent",
    "local_map",
    "lost",
    "lost_errors",
    "lost_locally",
    "start_worker",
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


def start_worker(parent_pid: int) -> None:
    """A local pool's ``initializer``: the worker ignores Ctrl-C (the parent decides what it
    means, and a worker's own KeyboardInterrupt traceback would only be noise), ends on
    SIGTERM, and dies with its parent (:func:`die_with_parent`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    die_with_parent(parent_pid)


@contextlib.contextmanager
def local_map(
    workers: int, update: Callable[[int, int], None] | None = None
) -> Iterator[Callable[..., Iterator[Any]]]:
    """An order-preserving ``map`` over ``workers`` local processes (one: this process, the
    builtin ``map``), each result counted as it comes back (``update(done, total)``). The
    workers leave Ctrl-C to this process and die with it (:func:`start_worker`); one that is
    killed ends the map with :func:`lost_locally`'s error. ``rda design`` certifies its
    plants with it."""
    pool = None
    if workers > 1:
        pool = ProcessPoolExecutor(workers, initializer=start_worker, initargs=(os.getpid(),))

    def counted(fn: Callable[..., Any], *iterables: Sequence[Any]) -> Iterator[Any]:
        total = len(iterables[0])
        results = map(fn, *iterables) if pool is None else pool.map(fn, *iterables)
        try:
            for done, result in enumerate(results, 1):
                if update is not None:
                    update(done, total)
                yield result
        except BrokenProcessPool as exc:
            raise lost_locally(exc) from None

    try:
        yield counted
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
