"""Nodes forked from a zygote (:mod:`rda.zygote`) behave as fresh ``python -m`` processes.

Every check compares with :class:`subprocess.Popen` of the same command line, or with what a
real process must show (/proc, process groups, signals). No timing is asserted anywhere:
waits are bounded only so that a broken run ends (:data:`HANG_S`).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from rda.child import spawn, wait_any
from rda.orchestrate import RunConfig, run
from rda.wiring import NodePlan
from rda.zygote import Zygote, ZygoteChild, ZygoteError

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="Linux only")

ROOT = Path(__file__).resolve().parents[1]
#: bounds a hang; never a pass/fail threshold
HANG_S = 120.0
TARGET = "tests.zygote_target"


def target(*args: str) -> list[str]:
    return [sys.executable, "-m", TARGET, *args]


def _alone() -> None:
    """Fail (naming them) if threads other than this one run: a zygote cannot fork then.
    Daemon threads of earlier tests that are ending get a moment to end first."""
    for thread in threading.enumerate():
        if thread is not threading.current_thread():
            thread.join(timeout=10.0)
    others = [t.name for t in threading.enumerate() if t is not threading.current_thread()]
    assert not others, f"threads still running, a zygote cannot start: {others}"


@pytest.fixture(scope="module")
def zygote() -> Iterator[Zygote]:
    _alone()
    z = Zygote.start([TARGET, "rda.cli"])
    assert z is not None, "Zygote.start returned None (RDA_ZYGOTE=0 set?)"
    try:
        yield z
    finally:
        z.close()


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, "PYTHONUNBUFFERED": "1", **extra}


def _forked(
    z: Zygote, argv: list[str], stdin: int | None = None, **extra: str
) -> tuple[ZygoteChild, Any]:
    """A forked node with stdout + stderr on a pipe; (the child, the pipe's read end)."""
    read_fd, write_fd = os.pipe()
    try:
        child = z.spawn(argv, stdin=stdin, stdout=write_fd, stderr=write_fd, env=_env(**extra),
                        cwd=ROOT)  # fmt: skip
    finally:
        os.close(write_fd)
    return child, os.fdopen(read_fd, "rb")


def _fresh(argv: list[str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, env=_env(), cwd=ROOT,
                            process_group=0)  # fmt: skip


@pytest.mark.parametrize(
    "argv",
    [
        target("exit", "0"),
        target("exit", "2"),
        target("exit", "300"),  # truncated to 8 bits, as exit(2) does: 44
        target("raise"),
        target("no-such-behaviour"),  # SystemExit with a message: status 1
        [sys.executable, "-m", "rda.cli", "gateway", "--no-such-option"],  # bad input: 2
    ],
    ids=["exit0", "exit2", "exit300", "raise", "message", "rda-bad-input"],
)
def test_exit_status_and_output_match_popen(zygote: Zygote, argv: list[str]) -> None:
    fresh = _fresh(argv)
    fresh_out, _ = fresh.communicate(timeout=HANG_S)
    child, out = _forked(zygote, argv)
    with out:
        forked_out = out.read()
    assert child.wait(HANG_S) == fresh.returncode
    assert child.returncode == fresh.returncode
    # the last line: the error message or the exception; tracebacks differ only in runpy frames
    assert forked_out.splitlines()[-1:] == fresh_out.splitlines()[-1:]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL, signal.SIGINT])
def test_signalled_status_matches_popen(zygote: Zygote, sig: signal.Signals) -> None:
    """The signal goes to the node's process group; the status is Popen's (minus the signal:
    an uncaught KeyboardInterrupt kills with SIGINT, as CPython does)."""
    fresh = _fresh(target("ready"))
    assert fresh.stdout is not None
    assert fresh.stdout.readline() == b"ready\n"
    os.killpg(fresh.pid, sig)
    fresh.communicate(timeout=HANG_S)
    child, out = _forked(zygote, target("ready"))
    with out:
        assert out.readline() == b"ready\n"
        assert child.poll() is None
        os.killpg(child.pid, sig)
        out.read()
    assert child.wait(HANG_S) == fresh.returncode == -int(sig)


def test_wait_timeout_and_command_line(zygote: Zygote) -> None:
    child, out = _forked(zygote, target("ready"))
    with out:
        assert out.readline() == b"ready\n"
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(timeout=0.01)
        # what ps and process scans (tests/test_cli_run.py) see: the node's command line
        cmdline = Path(f"/proc/{child.pid}/cmdline").read_bytes()
        assert b"\0-m\0tests.zygote_target\0ready\0" in cmdline
        os.killpg(child.pid, signal.SIGTERM)
        assert child.wait(HANG_S) == -signal.SIGTERM


def test_wait_any_wakes_when_a_node_exits(zygote: Zygote) -> None:
    """:func:`rda.child.wait_any` (what ``rda run`` waits on) works for forked nodes: the
    node's exit wakes it, and its status is still there for ``wait``."""
    node, out = _forked(zygote, target("exit", "5"))
    out.close()
    assert wait_any([node], HANG_S)
    assert node.wait(timeout=HANG_S) == 5


def test_warnings_and_logging_reach_stderr_as_in_a_fresh_interpreter(zygote: Zygote) -> None:
    """The zygote was forked inside pytest, which records warnings and captures logging; the
    node shows them on its stderr, as a fresh interpreter does (python-can reports an unclosed
    bus through logging: the HIL tests look for it in the node's output)."""
    fresh = _fresh(target("warn"))
    fresh_out, _ = fresh.communicate(timeout=HANG_S)
    child, out = _forked(zygote, target("warn"))
    with out:
        forked_out = out.read()
    assert child.wait(HANG_S) == fresh.returncode == 0
    assert b"UserWarning: zygote_target: a warning" in fresh_out
    assert b"zygote_target: a logged warning" in fresh_out
    assert forked_out == fresh_out


def test_output_arrives_live_and_in_full(zygote: Zygote) -> None:
    """The node prints 200 lines, then waits for its stdin to close: every line is read while
    it still runs."""
    stdin_r, stdin_w = os.pipe()
    try:
        child, out = _forked(zygote, target("lines", "200"), stdin=stdin_r)
    finally:
        os.close(stdin_r)
    with out:
        lines = [out.readline() for _ in range(200)]
        assert child.poll() is None  # still running: the lines came live
        os.close(stdin_w)
        rest = out.read()
    assert lines == [f"line {i}\n".encode() for i in range(200)]
    assert rest == b""
    assert child.wait(HANG_S) == 0


def test_env_cwd_and_process_group_are_the_nodes(zygote: Zygote, tmp_path: Path) -> None:
    assert "RDA_ZYGOTE_PROBE" not in os.environ
    read_fd, write_fd = os.pipe()
    try:
        env = {**_env(RDA_ZYGOTE_PROBE="node"), "PYTHONPATH": str(ROOT)}
        child = zygote.spawn(target("where", "a b"), stdout=write_fd, env=env, cwd=tmp_path)
    finally:
        os.close(write_fd)
    with os.fdopen(read_fd, "rb") as out:
        seen = json.loads(out.read())
    assert child.wait(HANG_S) == 0
    assert seen == {
        "cwd": str(tmp_path), "probe": "node", "pid": child.pid, "pgid": child.pid,
        "argv": [str(ROOT / "tests" / "zygote_target.py"), "where", "a b"],
    }  # fmt: skip
    assert os.getpgid(0) != child.pid
    assert os.getcwd() != str(tmp_path)  # the caller's is untouched


def _gone(pid: int) -> bool:
    """Not running: no /proc entry, or a zombie (reaped here when it is ours)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return True
    if state == "Z":
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)
        return True
    return False


@pytest.mark.parametrize("early", [True, False], ids=["early", "normal"])
def test_an_early_request_is_served_before_the_rest_of_the_preload(
    early: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``rda run`` asks for the hub the moment the zygote starts: an early request is forked
    as soon as the module being imported is in, not after the whole preload, and runs as it
    should; any other request (a node's) still waits for all of it."""
    go = tmp_path / "go"
    (tmp_path / "rda_test_gate.py").write_text(
        "import os, time\n"
        f"while not os.path.exists({str(go)!r}):  # opened once the request is on its way\n"
        "    time.sleep(0.001)\n"
    )
    (tmp_path / "rda_test_after.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))  # the zygote is a fork: it has this path
    _alone()
    z = Zygote.start(["rda_test_gate", "rda_test_after", TARGET])
    assert z is not None
    import rda.zygote as zygote_module

    real_send_fds = zygote_module.socket.send_fds

    def send_then_open_the_gate(*args: Any) -> int:
        sent = real_send_fds(*args)
        go.touch()  # the request is in the zygote's socket before its import of the gate ends
        return sent

    monkeypatch.setattr(zygote_module.socket, "send_fds", send_then_open_the_gate)
    modules = target("modules", "rda_test_gate", "rda_test_after")
    try:
        read_fd, write_fd = os.pipe()
        try:
            child = z.spawn(modules, stdout=write_fd, stderr=write_fd, env=_env(), cwd=ROOT,
                            early=early)  # fmt: skip
        finally:
            os.close(write_fd)
        with os.fdopen(read_fd, "rb") as out:
            text = out.read().decode()
        assert child.wait(timeout=HANG_S) == 0, text
        assert json.loads(text) == {"rda_test_gate": True, "rda_test_after": not early}
        monkeypatch.setattr(zygote_module.socket, "send_fds", real_send_fds)
        # The zygote goes on with its preload either way, and later nodes have all of it.
        later, out = _forked(z, modules)
        with out:
            text = out.read().decode()
        assert later.wait(timeout=HANG_S) == 0, text
        assert json.loads(text) == {"rda_test_gate": True, "rda_test_after": True}
    finally:
        z.close()


def test_killing_the_parent_leaves_nothing_behind() -> None:
    """A parent with a zygote and a node from it is SIGKILLed: both die with it."""
    parent = subprocess.Popen(target("spawn"), stdout=subprocess.PIPE, cwd=ROOT, env=_env(),
                              process_group=0)  # fmt: skip
    try:
        assert parent.stdout is not None
        pids = json.loads(parent.stdout.readline())
        assert not _gone(pids["zygote"]) and not _gone(pids["node"])
    finally:
        parent.kill()
        parent.wait()
    deadline = time.monotonic() + HANG_S
    while not (_gone(pids["zygote"]) and _gone(pids["node"])):
        assert time.monotonic() < deadline, f"still running after the parent died: {pids}"
        time.sleep(0.05)


def test_close_reaps_the_zygote_and_nodes_outlive_it() -> None:
    _alone()
    z = Zygote.start([TARGET])
    assert z is not None
    child, out = _forked(z, target("ready"))
    with out:
        assert out.readline() == b"ready\n"
        zygote_cmdline = Path(f"/proc/{z.pid}/cmdline").read_bytes()
        assert zygote_cmdline.startswith(f"rda-zygote\0parent={os.getpid()}\0".encode())
        z.close()
        assert _gone(z.pid)
        assert child.poll() is None  # still ours to wait for
        os.killpg(child.pid, signal.SIGTERM)
        assert child.wait(HANG_S) == -signal.SIGTERM
    with pytest.raises(ZygoteError):
        z.spawn(target("exit", "0"))


def test_a_dead_zygote_makes_child_spawn_fall_back_to_popen() -> None:
    _alone()
    z = Zygote.start([TARGET])
    assert z is not None
    try:
        os.kill(z.pid, signal.SIGKILL)
        with pytest.raises(ZygoteError):
            z.spawn(target("exit", "0"))
        proc = spawn(target("exit", "3"), z)
        assert isinstance(proc, subprocess.Popen)
        assert proc.wait(HANG_S) == 3
    finally:
        z.close()


def test_no_zygote_while_another_thread_runs_or_when_disabled(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    _alone()
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, name="busy")
    thread.start()
    try:
        assert Zygote.start([TARGET]) is None
    finally:
        stop.set()
        thread.join()
    monkeypatch.setenv("RDA_ZYGOTE", "0")
    assert Zygote.start([TARGET]) is None


def test_only_python_dash_m_is_forked(zygote: Zygote) -> None:
    for argv in ([sys.executable, "-c", "pass"], ["/bin/true"], [sys.executable, "-m"],
                 ["python3", "-m", TARGET, "exit", "0"]):  # fmt: skip
        with pytest.raises(ValueError):
            zygote.spawn(argv)
    proc = spawn([sys.executable, "-c", "import sys; sys.exit(4)"], zygote)
    assert isinstance(proc, subprocess.Popen)  # child.spawn falls back
    assert proc.wait(HANG_S) == 4
    forked = spawn(target("exit", "5"), zygote)
    assert isinstance(forked, ZygoteChild)
    assert forked.stdout is not None
    forked.stdout.read()
    forked.stdout.close()
    assert forked.wait(HANG_S) == 5


#: GatewayStatus: until the first SimSync the gateway says hello on its own clock, so how many
#: hellos (and the E2E counters of the statuses after them) differ between any two runs
STATUS_ID = "300"


def _frames_per_id(log: Path) -> dict[str, list[str]]:
    """Each ID's frames (data) in order, GatewayStatus left out (:data:`STATUS_ID`). Only the
    interleaving of IDs differs between two runs, not each ID's sequence."""
    frames: dict[str, list[str]] = defaultdict(list)
    for line in log.read_text().splitlines():
        can_id, _, data = line.split()[2].partition("#")
        if can_id != STATUS_ID:
            frames[can_id].append(data)
    return dict(frames)


def _lock_step(stats: dict[str, Any]) -> dict[str, Any]:
    """The gateway's stats without its count of GatewayStatus frames (:data:`STATUS_ID`)."""
    out = {k: v for k, v in stats.items() if k not in ("sent", "instances")}
    out["sent"] = {k: v for k, v in stats["sent"].items() if k != "GatewayStatus"}
    out["instances"] = [_lock_step({**i, "instances": []}) for i in stats["instances"]]
    return out


def test_rda_run_is_the_same_with_and_without_the_zygote(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A lock-step ``rda run`` over the remote hub: same stats and frames either way, and the
    hub and the nodes really were forked (or really not)."""
    kinds: list[str] = []
    real_spawn = spawn  # rda.child's, which rda.orchestrate calls

    def recording_spawn(argv: Any, zygote: Any = None, *, early: bool = False) -> Any:
        proc = real_spawn(argv, zygote, early=early)
        kinds.append(type(proc).__name__)
        return proc

    monkeypatch.setattr("rda.orchestrate.spawn", recording_spawn)  # the nodes
    monkeypatch.setattr("rda.remote_hub.spawn", recording_spawn)  # the hub
    results = {}
    for flag in ("1", "0"):
        monkeypatch.setenv("RDA_ZYGOTE", flag)
        _alone()
        kinds.clear()
        log = tmp_path / f"z{flag}.log"
        cfg = RunConfig(NodePlan(scenario="fig10", duration_s=2.0), "remote", log_path=log)
        results[flag] = run(cfg)
        assert kinds == (["ZygoteChild"] * 3 if flag == "1" else ["Popen"] * 3)
    forked, fresh = results["1"], results["0"]
    assert forked.vehicle_stats == fresh.vehicle_stats
    assert _lock_step(forked.gateway_stats) == _lock_step(fresh.gateway_stats)
    assert forked.gateway_stats["sent"]["GatewayStatus"] > 0
    assert _frames_per_id(forked.log_path) == _frames_per_id(fresh.log_path)
    assert len(_frames_per_id(forked.log_path)["500"]) == 200  # SimSync: 2 s at 100 Hz
