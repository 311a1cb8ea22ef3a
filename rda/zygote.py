"""Node processes forked from a pre-imported "zygote" instead of a fresh interpreter.

Why: in the HIL tier's emulated guest a fresh ``python -m rda.cli gateway`` spends 20-25 s
importing numpy, cantools, python-can and the node's modules, and the tier starts ~17 node
processes. A zygote imports them once; each node is then an ``os.fork()`` of it, which
starts in well under a second. Android starts its apps this way, and multiprocessing's
``forkserver`` is the same idea.

A forked node is still a real, separate OS process: its own pid and process group, real
signals, its own stdin/stdout/stderr, environment and working directory, and its exit status
is what :class:`subprocess.Popen` would report for ``python -m MODULE ARGS``. It runs the
module as ``python -m`` does (:func:`runpy.run_module` with ``sys.argv`` set), then exits as
CPython does: ``SystemExit`` codes, a traceback and status 1 for an uncaught exception, death
by SIGINT after an uncaught ``KeyboardInterrupt``; non-daemon threads are joined and atexit
callbacks run first. What is *not* fresh: the interpreter's options and ``sys.flags`` (which
is why only ``[sys.executable, "-m", MODULE, *args]`` is accepted), the hash seed, and
modules already imported keep the state the zygote gave them.

Exit statuses: the caller is made a *child subreaper* (``PR_SET_CHILD_SUBREAPER``) and the
zygote forks twice, so the node's parent, an intermediate process, exits at once and the
kernel re-parents the node to the caller. The caller then waits for it with ``os.waitpid``
exactly as Popen does: the status comes from the kernel, not from a message, and the pid
cannot be reused until the caller has reaped it (so signalling an unreaped node is as safe
as with Popen). The nodes do not depend on the zygote once started: a zygote that dies or is
closed leaves them running and waitable. The other design, the zygote staying the parent
and reporting statuses over its socket, needs a reader thread in the caller, leaves a window
in which the zygote has reaped a pid the caller still signals, and loses every status if the
zygote dies.

Parent death: the zygote asks for SIGKILL when the caller dies (``PR_SET_PDEATHSIG``); a
node asks for SIGTERM, as :func:`rda.child.parent_death_signal` does for a Popen child, but
only once it has been re-parented to the caller (it waits for ``os.getppid()`` to become the
caller's pid), since the intermediate's exit would otherwise fire it. The signal is tied to
the caller's thread that started the zygote: start it from the main thread.

Threads: forking a multi-threaded Python is unsafe (another thread may hold a lock the child
then waits for forever), so :meth:`Zygote.start` forks at once and refuses (returns None)
when more than one Python thread runs: start it before anything starts a thread. The zygote
sets ``OPENBLAS_NUM_THREADS`` and ``OMP_NUM_THREADS`` to 1 (unless set) before importing
numpy, which would otherwise start BLAS threads in it. A caller that has imported numpy
already (``rda run`` has) has one OpenBLAS worker thread per extra core, not seen by
:mod:`threading`; OpenBLAS's pthread build, which numpy ships, shuts its pool down before
any fork (a ``pthread_atfork`` handler), so that fork is safe. ``RDA_ZYGOTE=0`` turns it all
off: :meth:`Zygote.start` returns None and callers start fresh interpreters.

What ps shows: a fork's ``/proc/PID/cmdline`` would be the caller's; the node writes its own
argv there (over the caller's argument strings, so cut to their length).

File descriptors: every descriptor the zygote inherits (the caller's files, sockets and
pipes) is pointed at ``/dev/null`` rather than closed, so its number stays taken: a Python
object the caller left behind that closes "its" descriptor when collected cannot close a
node's bus socket that happened to reuse the number.

Linux only.
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import gc
import importlib
import io
import json
import os
import runpy
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Final, TextIO

__all__ = ["NODE_PRELOAD", "Zygote", "ZygoteChild", "ZygoteError", "enabled"]

#: what the nodes ``rda run`` and the HIL tests start import (measured with ``-X importtime``),
#: and the remote hub (``python -m can_remote``), whose modules come first: ``rda run`` asks
#: for the hub at once, and the zygote forks it as soon as they are in (``spawn(early=True)``)
NODE_PRELOAD: Final = (
    "can", "can_remote", "can_remote.server", "can_remote.client", "encodings.idna",
    "rda.hub_logger",
    "numpy", "numpy.random", "cantools", "can.interfaces.socketcan", "busnode.bus", "busnode.cli",
    "dbc.codec",
    "gateway.cli", "gateway.node", "vehicle_sim.cli", "vehicle_sim.node", "rda.cli",
    "rda.commands.gateway", "rda.commands.vehicle", "rda.commands.run", "rda.commands.simulate",
    "rda.commands.campaign", "rda.commands.design", "rda.commands.replay",
    "rda.commands.report", "rda.commands.bench", "rda.commands.hil",
)  # fmt: skip

_PR_SET_PDEATHSIG: Final = 1
_PR_SET_CHILD_SUBREAPER: Final = 36
_PR_GET_CHILD_SUBREAPER: Final = 37
#: the largest request (argv + environment) the zygote reads
_MAX_REQUEST: Final = 1 << 20
#: how long a spawn waits for the zygote's answer (the first waits for its imports, 20-70 s in
#: the emulated guest); bounds a hang only
_SPAWN_TIMEOUT_S: Final = 900.0
#: the warnings filters of a fresh CPython 3.11 without -W or -X dev, last one applied first
_DEFAULT_WARNINGS: Final = (
    ("ignore", ResourceWarning, ""),
    ("ignore", ImportWarning, ""),
    ("ignore", PendingDeprecationWarning, ""),
    ("ignore", DeprecationWarning, ""),
    ("default", DeprecationWarning, "__main__"),
)


class ZygoteError(OSError):
    """The zygote could not start a node (it died, or the node died before it was set up)."""


def enabled() -> bool:
    """False when ``RDA_ZYGOTE=0`` (the escape hatch) or off Linux."""
    return sys.platform.startswith("linux") and os.environ.get("RDA_ZYGOTE", "1") != "0"


def _libc_prctl() -> Any:
    return ctypes.CDLL(None, use_errno=True).prctl


_subreaper_lock = threading.Lock()
_subreaper_users = 0
_subreaper_was_set = False


def _claim_subreaper(prctl: Any) -> bool:
    """Make this process a child subreaper (counted, so the last user can undo it)."""
    global _subreaper_users, _subreaper_was_set
    with _subreaper_lock:
        if _subreaper_users == 0:
            state = ctypes.c_int(0)
            if prctl(_PR_GET_CHILD_SUBREAPER, ctypes.byref(state)) != 0:
                return False
            _subreaper_was_set = state.value != 0
            if not _subreaper_was_set and prctl(_PR_SET_CHILD_SUBREAPER, 1) != 0:
                return False
        _subreaper_users += 1
        return True


def _release_subreaper(prctl: Any) -> None:
    global _subreaper_users
    with _subreaper_lock:
        _subreaper_users -= 1
        if _subreaper_users == 0 and not _subreaper_was_set:
            prctl(_PR_SET_CHILD_SUBREAPER, 0)


class ZygoteChild:
    """A node forked by a :class:`Zygote`: the part of :class:`subprocess.Popen` the project
    uses (``pid``, ``args``, ``returncode``, ``poll``, ``wait``, ``send_signal``, ``stdout``).

    The node is a child of this process (see the module docstring), so ``wait`` is
    ``os.waitpid`` and ``returncode`` is Popen's: the exit status, or minus the signal that
    killed it.
    """

    def __init__(self, pid: int, args: Sequence[str], stdout: IO[bytes] | None) -> None:
        self.pid = pid
        self.args = list(args)
        self.stdout = stdout
        self.returncode: int | None = None
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"<ZygoteChild pid={self.pid} returncode={self.returncode}>"

    def _reap(self, flags: int) -> int | None:
        if not self._lock.acquire(blocking=flags != os.WNOHANG):
            return None  # another thread is waiting for it: as Popen.poll
        try:
            if self.returncode is not None:
                return self.returncode
            try:
                pid, status = os.waitpid(self.pid, flags)
            except ChildProcessError:  # reaped by someone else: Popen says 0 too
                self.returncode = 0
                return 0
            if pid == 0:
                return None
            self.returncode = os.waitstatus_to_exitcode(status)
            return self.returncode
        finally:
            self._lock.release()

    def poll(self) -> int | None:
        return self._reap(os.WNOHANG)

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the node to exit; ``subprocess.TimeoutExpired`` after ``timeout`` [s]."""
        if timeout is None:
            while True:
                code = self._reap(0)
                if code is not None:
                    return code
        deadline = time.monotonic() + timeout
        delay = 0.0005
        while True:
            code = self._reap(os.WNOHANG)
            if code is not None:
                return code
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise subprocess.TimeoutExpired(self.args, timeout)
            delay = min(delay * 2, remaining, 0.05)
            time.sleep(delay)

    def send_signal(self, sig: int) -> None:
        """Signal the node itself (not its group), while it is not reaped (no pid reuse)."""
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """A forked copy of this process that has imported ``preload`` and forks nodes on request.

    Start it with :meth:`start` (None: start fresh interpreters instead), start nodes with
    :meth:`spawn`, and :meth:`close` it (or use it as a context manager). Spawning is
    thread-safe; the nodes outlive :meth:`close` and are waited for as children of this
    process. A spawn waits until the preload is done, unless it asks to be ``early``: then
    it is forked between two of the preload's imports (the remote hub, which needs only
    python-can-remote, first in :data:`NODE_PRELOAD`).
    """

    def __init__(self, pid: int, sock: socket.socket, prctl: Any) -> None:
        self.pid = pid
        self._sock = sock
        self._prctl = prctl
        self._lock = threading.Lock()
        self._closed = False  # no more requests
        self._reaped = False

    @classmethod
    def start(cls, preload: Sequence[str] = NODE_PRELOAD) -> Zygote | None:
        """Fork the zygote now. None when disabled (``RDA_ZYGOTE=0``), not on Linux, when
        another thread runs, or when this process cannot become a child subreaper."""
        if not enabled() or threading.active_count() != 1:
            return None
        try:
            prctl = _libc_prctl()
        except (OSError, AttributeError):
            return None
        if not _claim_subreaper(prctl):
            return None
        parent_sock, child_sock = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        caller = os.getpid()
        for stream in (sys.stdout, sys.stderr):  # else the child holds a copy of the buffer
            with contextlib.suppress(Exception):
                stream.flush()
        try:
            pid = os.fork()
        except OSError:
            parent_sock.close()
            child_sock.close()
            _release_subreaper(prctl)
            return None
        if pid == 0:  # the zygote: never returns into the caller's code
            code = 1
            try:
                parent_sock.close()
                _zygote_main(child_sock, caller, prctl, list(preload))
                code = 0
            except BaseException:
                with contextlib.suppress(BaseException):
                    traceback.print_exc()
            finally:
                os._exit(code)
        child_sock.close()
        return cls(pid, parent_sock, prctl)

    def spawn(
        self,
        argv: Sequence[str],
        *,
        stdin: int | None = None,
        stdout: int | None = None,
        stderr: int | None = None,
        env: Mapping[str, str] | None = None,
        cwd: str | os.PathLike[str] | None = None,
        early: bool = False,
    ) -> ZygoteChild:
        """Fork a node running ``argv`` = ``[sys.executable, "-m", MODULE, *args]``.

        ``stdin``, ``stdout``, ``stderr``: file descriptors the node gets as 0, 1, 2 (None:
        ``/dev/null``); the caller keeps its own copies. ``env`` and ``cwd`` default to this
        process's, now. ``early``: fork it as soon as the preload module being imported is
        in, rather than after the whole preload; the node then imports the rest it needs
        itself (``rda run``'s hub, whose modules come first in :data:`NODE_PRELOAD`). Raises
        ValueError for any other form of ``argv`` and :class:`ZygoteError` when the zygote
        cannot start it.
        """
        module, args = supported_argv(argv)
        request = {
            "module": module,
            "args": args,
            "env": dict(os.environ if env is None else env),
            "cwd": os.fspath(cwd) if cwd is not None else os.getcwd(),
            "given": [fd is not None for fd in (stdin, stdout, stderr)],
            "early": early,
        }
        fds = [fd for fd in (stdin, stdout, stderr) if fd is not None]
        reply = self._ask(request, fds)
        if "error" in reply:
            raise ZygoteError(str(reply["error"]))
        return ZygoteChild(int(reply["pid"]), argv, None)

    def wait_ready(self) -> None:
        """Return once the zygote has imported its preload modules and serves requests (a
        spawn waits for that anyway; this is for timing the two apart)."""
        self._ask({"ping": True}, [])

    def _ask(self, request: dict[str, Any], fds: list[int]) -> dict[str, Any]:
        """One request, one answer. A zygote that fails to answer is killed and not asked
        again: a late answer would otherwise be taken for the next request's."""
        with self._lock:
            if self._closed:
                raise ZygoteError("the zygote is closed")
            try:
                self._sock.settimeout(_SPAWN_TIMEOUT_S)
                socket.send_fds(self._sock, [json.dumps(request).encode()], fds)
                answer = self._sock.recv(4096)
                if not answer:
                    raise ZygoteError("the zygote has exited")
                reply: dict[str, Any] = json.loads(answer)
                return reply
            except (OSError, ValueError) as exc:
                self._closed = True
                self._sock.close()
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, signal.SIGKILL)  # not reaped yet: close() does that
                if isinstance(exc, ZygoteError):
                    raise
                raise ZygoteError(f"the zygote did not answer: {exc}") from exc

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the zygote (it exits when its socket closes) and reap it. Nodes keep running."""
        with self._lock:
            if self._reaped:
                return
            self._reaped = True
            self._closed = True
            self._sock.close()
        reaper = ZygoteChild(self.pid, ["zygote"], None)
        try:
            reaper.wait(timeout_s)
        except subprocess.TimeoutExpired:
            os.kill(self.pid, signal.SIGKILL)
        finally:
            reaper.wait()
            _release_subreaper(self._prctl)

    def __enter__(self) -> Zygote:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def supported_argv(argv: Sequence[str]) -> tuple[str, list[str]]:
    """``(MODULE, args)`` of ``[sys.executable, "-m", MODULE, *args]``; ValueError else."""
    if len(argv) < 3 or argv[0] != sys.executable or argv[1] != "-m" or not argv[2]:
        raise ValueError(f"a zygote runs only [sys.executable, '-m', MODULE, ...], not {argv!r}")
    if argv[2].startswith("-"):
        raise ValueError(f"not a module name: {argv[2]!r}")
    return argv[2], list(argv[3:])


# --------------------------------------------------------------------------- the zygote
def _zygote_main(sock: socket.socket, caller: int, prctl: Any, preload: list[str]) -> None:
    prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL))
    if os.getppid() != caller:  # the caller died before prctl took effect
        return
    os.setpgid(0, 0)  # a Ctrl-C or a signal to the caller's group is the caller's to handle
    _show_argv(["rda-zygote", f"parent={caller}"])  # in ps, not a second copy of the caller
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    _blank_inherited_fds(keep={2, sock.fileno()})
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    atexit._clear()  # the caller's exit callbacks are not the nodes'
    if "logging" in sys.modules:  # ...but a fresh process that imported logging flushes it
        import logging

        atexit.register(logging.shutdown)
    deferred: tuple[bytes, list[int]] | None = None
    for name in preload:  # a module that fails to import is the node's to report
        with contextlib.suppress(Exception):
            __import__(name)
        # A request marked early (the hub's, whose modules come first) is served as soon as
        # they are in; any other waits for the whole preload (and the freeze below). The
        # caller waits for each answer, so nothing comes after a deferred request.
        if deferred is None and select.select([sock], [], [], 0.0)[0]:
            received = _receive(sock)
            if received is None:
                return
            if _early(received[0]):
                _answer(sock, *received, caller, prctl)
            else:
                deferred = received
    # Everything the zygote holds (the caller's heap, the preloaded modules) out of the nodes'
    # garbage collections: a full collection would walk all of it in every node, and write
    # each object's GC header, copying every page of it (copy-on-write); under the HIL tier's
    # emulation both are slow. The gc module's docs give this recipe for fork without exec.
    gc.collect()
    gc.freeze()
    sock.settimeout(None)
    if deferred is not None:
        _answer(sock, *deferred, caller, prctl)
    while (received := _receive(sock)) is not None:
        _answer(sock, *received, caller, prctl)


def _receive(sock: socket.socket) -> tuple[bytes, list[int]] | None:
    """One request and the descriptors that came with it; None once the caller has closed the
    socket."""
    try:
        data, fds, _, _ = socket.recv_fds(sock, _MAX_REQUEST, 3)
    except OSError:
        return None
    return (data, fds) if data else None


def _early(data: bytes) -> bool:
    try:
        request = json.loads(data)
    except ValueError:
        return False
    return isinstance(request, dict) and request.get("early") is True


def _answer(
    sock: socket.socket, data: bytes, fds: list[int], caller: int, prctl: Any
) -> None:
    """Answer one request: a pong, or the pid of the node forked for it, or the error."""
    reply: dict[str, Any]
    try:
        request = json.loads(data)
        if request.get("ping"):
            reply = {"pong": True}
        else:
            reply = {"pid": _fork_node(request, fds, sock, caller, prctl)}
    except Exception as exc:
        reply = {"error": f"{type(exc).__name__}: {exc}"}
    finally:
        for fd in fds:
            os.close(fd)
    sock.sendall(json.dumps(reply).encode())


def _blank_inherited_fds(keep: set[int]) -> None:
    """Point every inherited descriptor but ``keep`` at /dev/null (see the module docstring)."""
    null = os.open(os.devnull, os.O_RDWR)
    for name in os.listdir("/proc/self/fd"):
        fd = int(name)
        if fd in keep or fd == null:
            continue
        with contextlib.suppress(OSError):  # the listing's own descriptor is gone by now
            os.dup2(null, fd, inheritable=False)


def _fork_node(
    request: dict[str, Any], fds: list[int], sock: socket.socket, caller: int, prctl: Any
) -> int:
    """Fork an intermediate that forks the node and exits; return the node's pid once the
    node has been re-parented to the caller and is in its own process group."""
    ready_r, ready_w = os.pipe()
    middle = os.fork()
    if middle == 0:
        code = 1
        try:
            os.close(ready_r)
            me = os.getpid()  # the node's parent until it exits (read before: it may be gone)
            node = os.fork()
            code = _node_main(request, fds, sock, ready_w, me, caller, prctl) if node == 0 else 0
        except BaseException:
            with contextlib.suppress(BaseException):
                traceback.print_exc()
        finally:
            os._exit(code)
    os.close(ready_w)
    try:
        os.waitpid(middle, 0)
        with os.fdopen(ready_r, "rb", closefd=False) as ready:
            text = ready.read()
    finally:
        os.close(ready_r)
    if not text:
        raise ZygoteError("the node died before it was set up")
    return int(text)


# ------------------------------------------------------------------------------ the node
def _node_main(
    request: dict[str, Any],
    fds: list[int],
    sock: socket.socket,
    ready_w: int,
    middle: int,
    caller: int,
    prctl: Any,
) -> int:
    """Set the node up, tell the zygote its pid, run the module; the exit code (or death)."""
    os.setpgid(0, 0)
    _default_signals()
    while os.getppid() == middle:  # until the intermediate has exited
        time.sleep(0.0005)
    if os.getppid() != caller:  # the caller is gone
        return 1
    prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM))
    if os.getppid() != caller:  # it died before prctl took effect
        os.kill(os.getpid(), signal.SIGKILL)
    sock.close()
    os.write(ready_w, str(os.getpid()).encode())
    os.close(ready_w)

    given = iter(fds)
    null = os.open(os.devnull, os.O_RDWR)
    targets = [next(given) if flag else null for flag in request["given"]]
    for target, fd in zip(targets, (0, 1, 2), strict=True):
        os.dup2(target, fd)  # inheritable, as a fresh process's 0, 1, 2
    for fd in {*fds, null} - {0, 1, 2}:
        os.close(fd)

    _show_argv([sys.executable, "-m", request["module"], *request["args"]])
    os.chdir(request["cwd"])
    env: dict[str, str] = request["env"]
    _python_path(env)
    os.environ.clear()
    os.environ.update(env)
    _fresh_stdio(unbuffered=bool(env.get("PYTHONUNBUFFERED")))
    sys.excepthook = sys.__excepthook__
    threading.excepthook = threading.__excepthook__
    sys.orig_argv = [sys.executable, "-m", request["module"], *request["args"]]
    _fresh_warnings(env.get("PYTHONWARNINGS", ""))
    _fresh_logging()
    return _run_module(request["module"], request["args"])


def _show_argv(argv: Sequence[str]) -> None:
    """Put ``argv`` in ``/proc/self/cmdline`` (what ps, pgrep and the tests' process scans
    read), which a fork would otherwise show as the caller's. It is written over the caller's
    own argument strings, through ``/proc/self/mem``, so it is cut to their length."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        fields = Path("/proc/self/stat").read_text().rpartition(")")[2].split()
        start, end = int(fields[45]), int(fields[46])  # arg_start, arg_end: fields 48, 49
        if end <= start:
            return
        text = "\0".join(argv).encode()
        if len(text) >= end - start:  # no room for the interpreter's path: its name will do
            text = "\0".join([os.path.basename(argv[0]), *argv[1:]]).encode()
        text = text[: end - start - 1].ljust(end - start, b"\0")
        with open("/proc/self/mem", "r+b", buffering=0) as mem:
            mem.seek(start)
            mem.write(text)


def _default_signals() -> None:
    """The dispositions of a fresh CPython: SIGINT raises KeyboardInterrupt, SIGPIPE and
    SIGXFSZ ignored, every other default; nothing blocked; no wakeup fd."""
    signal.pthread_sigmask(signal.SIG_SETMASK, [])
    with contextlib.suppress(ValueError):
        signal.set_wakeup_fd(-1)
    for sig in signal.valid_signals():
        if sig in (signal.SIGKILL, signal.SIGSTOP):
            continue
        if sig == signal.SIGINT:
            handler: Any = signal.default_int_handler
        elif sig in (signal.SIGPIPE, signal.SIGXFSZ):
            handler = signal.SIG_IGN
        else:
            handler = signal.SIG_DFL
        with contextlib.suppress(OSError, ValueError):
            if signal.getsignal(sig) is not handler:
                signal.signal(sig, handler)


def _python_path(env: Mapping[str, str]) -> None:
    """``sys.path`` as ``python -m`` would build it here: the working directory first, then
    the requested ``PYTHONPATH`` when it is not the zygote's."""
    rest = sys.path[1:]
    extra = env.get("PYTHONPATH", "")
    if extra and extra != os.environ.get("PYTHONPATH", ""):
        rest = [p for p in extra.split(os.pathsep) if p] + rest
    sys.path[:] = [os.getcwd(), *rest]


def _stream(fd: int, write: bool, unbuffered: bool, like: TextIO | None) -> TextIO:
    """A standard stream on ``fd`` as CPython's ``create_stdio`` makes it."""
    encoding = getattr(like, "encoding", None) or "utf-8"
    errors = getattr(like, "errors", None) or ("backslashreplace" if fd == 2 else "strict")
    raw_only = write and unbuffered
    mode = "wb" if write else "rb"
    binary: Any = open(fd, mode, buffering=0 if raw_only else -1, closefd=False)  # noqa: SIM115
    line_buffering = write and not unbuffered and (fd == 2 or os.isatty(fd))
    return io.TextIOWrapper(
        binary, encoding=encoding, errors=errors, newline="\n",
        line_buffering=line_buffering, write_through=raw_only,
    )  # fmt: skip


def _fresh_stdio(unbuffered: bool) -> None:
    for name, fd in (("stdin", 0), ("stdout", 1), ("stderr", 2)):
        stream = _stream(fd, fd != 0, unbuffered, getattr(sys, f"__{name}__"))
        setattr(sys, name, stream)
        setattr(sys, f"__{name}__", stream)


def _fresh_warnings(options: str) -> None:
    """The warnings module of a fresh interpreter: its own way of showing a warning (a caller
    inside ``catch_warnings(record=True)``, as pytest runs a test, would have replaced it with
    a list's append) and its default filters, plus ``PYTHONWARNINGS``."""
    importlib.reload(warnings)
    warnings.resetwarnings()
    for action, category, module in _DEFAULT_WARNINGS:
        warnings.filterwarnings(action, category=category, module=module)  # type: ignore[arg-type]
    opts = [o for o in options.split(",") if o]
    if opts:
        with contextlib.suppress(Exception):
            warnings._processoptions(opts)  # type: ignore[attr-defined]


def _fresh_logging() -> None:
    """The root logger of a fresh interpreter: no handlers (so a warning reaches stderr
    through ``logging.lastResort``, as python-can's "not properly shut down" does), level
    WARNING, nothing disabled. A caller's own handlers (pytest's capture) are not the node's."""
    if "logging" not in sys.modules:
        return
    import logging

    for handler in list(logging.root.handlers):
        logging.root.removeHandler(handler)
    logging.root.setLevel(logging.WARNING)
    logging.disable(logging.NOTSET)


def _run_module(module: str, args: list[str]) -> int:
    """Run ``module`` as ``python -m`` does and end as CPython does (module docstring)."""
    sys.argv = ["-m", *args]  # run_module puts the module's path in argv[0]
    sys.modules.pop(module, None)  # preloaded: else runpy warns, and a fresh run re-executes it
    interrupted = False
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
        code = 0
    except SystemExit as exc:
        code = _exit_code(exc)
    except BaseException as exc:
        interrupted = isinstance(exc, KeyboardInterrupt)
        sys.excepthook(type(exc), exc, _user_frames(exc.__traceback__))
        code = 1
    _finalize()
    if interrupted:  # as CPython: die by SIGINT, so the parent sees it (-2 from Popen)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)
        return 130
    return code


def _exit_code(exc: SystemExit) -> int:
    code = exc.code
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    with contextlib.suppress(Exception):
        print(code, file=sys.stderr)
    return 1


def _user_frames(tb: TracebackType | None) -> TracebackType | None:
    """Drop this module's and runpy's frames from the top of a traceback."""
    ours = {__file__, runpy.run_module.__code__.co_filename}
    while tb is not None and tb.tb_frame.f_code.co_filename in ours:
        tb = tb.tb_next
    return tb


def _finalize() -> None:
    """What ``Py_FinalizeEx`` does before the process ends: join the non-daemon threads, run
    the atexit callbacks, flush stdout and stderr."""
    main = threading.current_thread()
    for thread in threading.enumerate():
        if thread is not main and not thread.daemon:
            with contextlib.suppress(Exception):
                thread.join()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
