"""``rda hil``'s decisions and plumbing, on the host, with no VM and no install.

The machine is behind :class:`tools.hil.cli.Probes`; where a test uses the real probes,
``RDA_HIL_NO_INSTALL=1`` and an empty ``PATH`` make sure nothing is installed or booted.
"""

from __future__ import annotations

import argparse
import os
import stat
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NoReturn

import pytest

from rda_base.errors import UsageError
from tools.hil import cli as hil
from tools.hil import vm as hil_vm


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="rda")
    hil.add_subparser(parser.add_subparsers(dest="command"))
    return parser.parse_args(["hil", *argv])


def fake_assets(tmp_path: Path) -> hil_vm.VmAssets:
    return hil_vm.VmAssets(
        cache_dir=tmp_path / "cache",
        kernel_version="6.1.0-0-amd64",
        vmlinuz=tmp_path / "vmlinuz",
        vng=tmp_path / "vng",
    )


def never(*_: Any, **__: Any) -> NoReturn:
    raise AssertionError("must not be called")


def no_vcan(_: str) -> bool:
    return False


class Recorder:
    """A fake runner: remembers its call, returns ``rc`` (or raises ``exc``)."""

    def __init__(self, rc: int = 0, exc: Exception | None = None) -> None:
        self.rc, self.exc = rc, exc
        self.args: tuple[Any, ...] = ()
        self.kwargs: dict[str, Any] = {}

    def __call__(self, *args: Any, **kwargs: Any) -> int:
        self.args, self.kwargs = args, kwargs
        if self.exc is not None:
            raise self.exc
        return self.rc


@pytest.fixture
def bare_host(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A PATH with nothing on it (so no qemu), installing off, and CI unset."""
    empty = tmp_path / "empty-bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.setenv("RDA_HIL_NO_INSTALL", "1")
    monkeypatch.delenv("CI", raising=False)
    return tmp_path


def vm_probes(**overrides: Callable[..., Any]) -> hil.Probes:
    base: dict[str, Callable[..., Any]] = {
        "host_has_vcan": no_vcan,
        "try_create_vcan": no_vcan,
        "run_on_host": never,
        "run_log_checks": Recorder(rc=0),
        "warm_bytecode": lambda root, args: (0.0, None),
        "precompute_references": lambda root, out: (0.0, None),
    }
    return hil.Probes(**{**base, **overrides})


# -- the decisions -------------------------------------------------------------------------


def test_skipped_with_one_line_when_the_vm_cannot_be_prepared(
    bare_host: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    args = parse("--out", str(bare_host / "out"), "--cache", str(bare_host / "cache"))
    rc = hil.execute(args, vm_probes(), os.environ)
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    skipped = [line for line in out if line.startswith("HIL tier skipped: ")]
    assert len(skipped) == 1
    assert "qemu-system-x86" in skipped[0]


def test_ci_fails_with_the_reason_when_the_vm_cannot_be_prepared(
    bare_host: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("CI", "true")
    args = parse("--out", str(bare_host / "out"), "--cache", str(bare_host / "cache"))
    rc = hil.execute(args, vm_probes(), os.environ)
    err = capsys.readouterr().err
    assert rc == 1
    assert err.startswith("HIL tier could not run: ")
    assert "RDA_HIL_NO_INSTALL" in err


@pytest.mark.skipif(hil_vm.host_has_vcan("vcan0"), reason="this host has vcan0: it would run")
@pytest.mark.parametrize(("ci", "expected_rc", "expected"), [
    (None, 0, "HIL tier skipped: "),
    ("true", 1, "HIL tier could not run: "),
])  # fmt: skip
def test_the_command_line_without_qemu(
    tmp_path: Path, ci: str | None, expected_rc: int, expected: str
) -> None:
    empty = tmp_path / "empty-bin"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update(PATH=str(empty), RDA_HIL_NO_INSTALL="1", **({"CI": ci} if ci else {}))
    argv = ["hil", "--out", str(tmp_path / "out"), "--cache", str(tmp_path / "cache")]
    proc = subprocess.run(
        [sys.executable, "-m", "rda.cli", *argv],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == expected_rc, proc.stdout + proc.stderr
    assert expected in proc.stdout + proc.stderr


def test_host_with_vcan_runs_pytest_here(tmp_path: Path) -> None:
    on_host = Recorder(rc=0)
    probes = hil.Probes(
        host_has_vcan=lambda ch: ch == "vcan0",
        try_create_vcan=no_vcan,  # no vcan1 either: one worker
        prepare=never,
        run_on_host=on_host,
        run_in_vm=never,
        run_log_checks=Recorder(rc=0),
    )
    out = tmp_path / "out"
    rc = hil.execute(parse("--out", str(out), "--pytest-args", "-k smoke -x"), probes, {})
    assert rc == 0
    (argv,) = on_host.args
    assert argv[:6] == [sys.executable, "-m", "pytest", "-m", "hil", "tests/hil"]
    assert argv[-3:] == ["-k", "smoke", "-x"]
    assert ["--junitxml", str(out / "report.xml")] == argv[argv.index("--junitxml") :][:2]
    assert on_host.kwargs["env"]["RDA_HIL_OUT"] == str(out)
    assert on_host.kwargs["env"]["RDA_HIL_CHANNELS"] == "vcan0"
    assert "-n" not in argv
    assert on_host.kwargs["log_path"] == out / "pytest.log"


def test_host_with_two_channels_runs_two_workers(tmp_path: Path) -> None:
    on_host = Recorder(rc=0)
    made: list[str] = []

    def create(channel: str) -> bool:
        made.append(channel)
        return channel == "vcan1"

    probes = hil.Probes(host_has_vcan=lambda ch: ch == "vcan0", try_create_vcan=create,
                        prepare=never, run_on_host=on_host, run_in_vm=never,
                        run_log_checks=Recorder(rc=0))  # fmt: skip
    assert hil.execute(parse("--out", str(tmp_path), "--workers", "3"), probes, {}) == 0
    (argv,) = on_host.args
    assert made == ["vcan1", "vcan2"]  # vcan2 could not be made: two workers
    assert argv[argv.index("-n") :][:4] == ["-n", "2", "--dist", "loadgroup"]
    assert on_host.kwargs["env"]["RDA_HIL_CHANNELS"] == "vcan0,vcan1"


def test_host_where_vcan0_can_be_created_runs_here(tmp_path: Path) -> None:
    on_host = Recorder(rc=3)
    probes = hil.Probes(host_has_vcan=no_vcan, try_create_vcan=lambda ch: True,
                        prepare=never, run_on_host=on_host, run_in_vm=never,
                        run_log_checks=Recorder(rc=0))  # fmt: skip
    assert hil.execute(parse("--out", str(tmp_path)), probes, {}) == 3


def test_vm_gets_the_pytest_command_the_out_dir_and_the_venv_path(tmp_path: Path) -> None:
    in_vm = Recorder(rc=0)
    cache = tmp_path / "cache"
    prepared: list[Path] = []

    def prepare(path: Path) -> hil_vm.VmAssets:
        prepared.append(path)
        return fake_assets(tmp_path)

    out = tmp_path / "out"
    args = parse("--out", str(out), "--cache", str(cache))
    rc = hil.execute(args, vm_probes(prepare=prepare, run_in_vm=in_vm), {"CI": "true"})
    assert rc == 0
    assert prepared == [cache]
    _, command, rwdirs, timeout_s = in_vm.args
    assert "-m pytest -m hil tests/hil" in command
    assert rwdirs == [out]
    assert 0 < timeout_s <= hil.DEFAULT_TIMEOUT_S
    env = in_vm.kwargs["env"]
    assert env["PATH"].split(os.pathsep)[0] == str(Path(sys.executable).parent)
    assert env["RDA_HIL_OUT"] == str(out)
    assert env["CI"] == "true"
    assert in_vm.kwargs["cwd"] == hil.repo_root()
    # one pytest-xdist worker per guest channel, each channel brought up by the guest
    assert in_vm.kwargs["channels"] == list(hil_vm.GUEST_CHANNELS)
    assert env["RDA_HIL_CHANNELS"] == ",".join(hil_vm.GUEST_CHANNELS)
    assert f"-n {len(hil_vm.GUEST_CHANNELS)} --dist loadgroup" in command


def test_the_guest_brings_up_every_channel() -> None:
    assert hil_vm.vcan_setup(["vcan0", "vcan1"]) == (
        "modprobe vcan && ip link add dev vcan0 type vcan && ip link set up vcan0"
        " && ip link add dev vcan1 type vcan && ip link set up vcan1"
    )
    with pytest.raises(ValueError, match="vcanN"):
        hil_vm.vcan_setup(["vcan0; reboot"])


@pytest.mark.parametrize(("environ", "expected"), [
    ({}, "vcan0"),
    ({"RDA_HIL_CHANNELS": "vcan0,vcan1"}, "vcan0"),
    ({"RDA_HIL_CHANNELS": "vcan0,vcan1", "PYTEST_XDIST_WORKER": "gw1"}, "vcan1"),
])  # fmt: skip
def test_each_xdist_worker_has_its_own_channel(environ: dict[str, str], expected: str) -> None:
    from tests.hil.conftest import worker_channel

    assert worker_channel(environ) == expected
    with pytest.raises(pytest.UsageError, match="gw2"):
        worker_channel({**environ, "PYTEST_XDIST_WORKER": "gw2"})


def test_cache_defaults_to_the_environment_variable(tmp_path: Path) -> None:
    prepared: list[Path] = []

    def prepare(path: Path) -> hil_vm.VmAssets:
        prepared.append(path)
        raise hil_vm.VmUnavailableError("stop here")

    environ = {"RDA_HIL_CACHE": str(tmp_path / "c")}
    assert hil.execute(parse("--out", str(tmp_path)), vm_probes(prepare=prepare), environ) == 0
    assert prepared == [tmp_path / "c"]


@pytest.mark.parametrize("rc", [1, hil.NO_TESTS_COLLECTED])
def test_pytest_failures_and_no_tests_are_the_exit_status(
    tmp_path: Path, rc: int, capsys: pytest.CaptureFixture[str]
) -> None:
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=Recorder(rc=rc))
    assert hil.execute(parse("--out", str(tmp_path)), probes, {"CI": "true"}) == rc
    if rc == hil.NO_TESTS_COLLECTED:
        assert "ran no test" in capsys.readouterr().err


@pytest.mark.parametrize(("environ", "expected_rc"), [({}, 0), ({"CI": "true"}, 1)])
def test_vm_that_does_not_boot_is_skipped_locally_and_fails_in_ci(
    tmp_path: Path, environ: Mapping[str, str], expected_rc: int
) -> None:
    in_vm = Recorder(exc=hil_vm.VmUnavailableError("the VM did not run the command"))
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=in_vm)
    assert hil.execute(parse("--out", str(tmp_path)), probes, environ) == expected_rc


def test_timeout_fails_even_outside_ci(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    in_vm = Recorder(exc=hil_vm.HilTimeoutError("vng ran longer than 5 s and was stopped"))
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=in_vm)
    assert hil.execute(parse("--out", str(tmp_path), "--timeout", "5"), probes, {}) == 1
    assert "HIL tier failed: vng ran longer" in capsys.readouterr().err


def test_no_vm_insists_on_host_vcan(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    probes = vm_probes(prepare=never, run_in_vm=never)
    assert hil.execute(parse("--out", str(tmp_path), "--no-vm"), probes, {}) == 1
    assert "--no-vm" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["--pytest-args", "-k 'unclosed"], ["--timeout", "0"], ["--workers", "0"],
        ["--timeout", "nan"], ["--timeout", "inf"],  # both passed the check
        ["--out", "FILE"], ["--out", "FILE/sub"],  # FileExistsError, NotADirectoryError
    ],
)
def test_bad_options_are_usage_errors(tmp_path: Path, argv: list[str]) -> None:
    (tmp_path / "file").write_text("")
    argv = [a.replace("FILE", str(tmp_path / "file")) for a in argv]
    with pytest.raises(UsageError):
        hil.execute(parse("--out", str(tmp_path), *argv), vm_probes(), {})


# -- the library ---------------------------------------------------------------------------


def test_prepare_without_install_says_what_is_missing(bare_host: Path) -> None:
    lines: list[str] = []
    with pytest.raises(hil_vm.VmUnavailableError, match=r"qemu-system-x86.*RDA_HIL_NO_INSTALL"):
        hil_vm.prepare(bare_host / "cache", progress=lines.append)
    assert lines == []


def test_default_cache_dir() -> None:
    assert hil_vm.default_cache_dir({"RDA_HIL_CACHE": "/x/y"}) == Path("/x/y")
    assert hil_vm.default_cache_dir({}) == Path("~/.cache/rda-hil").expanduser()


def test_run_streamed_tees_output_and_returns_the_status(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    rc = hil_vm.run_streamed(["sh", "-c", "echo hello; exit 4"], timeout_s=30, log_path=log)
    assert rc == 4
    assert log.read_text() == "hello\n"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def test_run_streamed_leaves_nothing_running(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"
    script = f"sleep 60 >/dev/null 2>&1 & echo $! > {pid_file}; exit 0"
    assert hil_vm.run_streamed(["sh", "-c", script], timeout_s=30) == 0
    grandchild = int(pid_file.read_text())
    deadline = time.monotonic() + 5
    while _alive(grandchild) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(grandchild)


def test_run_streamed_times_out_and_kills(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"
    started = time.monotonic()
    with pytest.raises(hil_vm.HilTimeoutError, match="longer than"):
        hil_vm.run_streamed(["sh", "-c", f"echo $$ > {pid_file}; sleep 60"], timeout_s=0.5)
    assert time.monotonic() - started < 10
    assert not _alive(int(pid_file.read_text()))


# run_in_vm against a fake vng that runs the guest script on the host, with fake modprobe/ip

FAKE_VNG = """#!/bin/sh
printf '%s\\n' "$@" > "$(dirname "$0")/argv"
while [ $# -gt 0 ]; do
    if [ "$1" = --exec ]; then exec sh -c "$2"; fi
    shift
done
exit 64
"""


def _executable(path: Path, text: str) -> Path:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR)
    return path


@pytest.fixture
def fake_vm(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[[str], hil_vm.VmAssets]:
    def make(vcan_setup: str) -> hil_vm.VmAssets:
        bin_dir = tmp_path / "bin"
        bin_dir.mkdir(exist_ok=True)
        for tool in ("modprobe", "ip"):
            _executable(bin_dir / tool, f"#!/bin/sh\n{vcan_setup}\n")
        # the guest's mounts, recorded (never run on the host)
        _executable(bin_dir / "mount", f'#!/bin/sh\necho "$@" >> {tmp_path}/mounts\n')
        _executable(bin_dir / "vng", FAKE_VNG)
        monkeypatch.setenv("PATH", os.pathsep.join([str(bin_dir), os.environ["PATH"]]))
        assets = fake_assets(tmp_path)
        return hil_vm.VmAssets(assets.cache_dir, assets.kernel_version, assets.vmlinuz,
                               vng=bin_dir / "vng")  # fmt: skip

    return make


def test_run_in_vm_returns_the_guest_status_and_passes_env(
    fake_vm: Callable[[str], hil_vm.VmAssets], tmp_path: Path
) -> None:
    out = tmp_path / "out"
    out.mkdir()
    command = f'echo "$RDA_HIL_OUT" > {out}/seen; exit 3'
    rc = hil_vm.run_in_vm(fake_vm("exit 0"), command, [out], 30, env={"RDA_HIL_OUT": "x y"})
    assert rc == 3
    assert (out / "seen").read_text() == "x y\n"


def test_run_in_vm_reports_a_vcan_setup_failure(
    fake_vm: Callable[[str], hil_vm.VmAssets], tmp_path: Path
) -> None:
    with pytest.raises(hil_vm.VmUnavailableError, match="vcan0 could not be set up"):
        hil_vm.run_in_vm(fake_vm("exit 1"), "true", [], 30)


def test_run_in_vm_reports_a_vm_that_ran_nothing(tmp_path: Path) -> None:
    vng = _executable(tmp_path / "vng", "#!/bin/sh\nexit 255\n")
    assets = hil_vm.VmAssets(tmp_path / "cache", "6.1.0-0-amd64", tmp_path / "vmlinuz", vng)
    with pytest.raises(hil_vm.VmUnavailableError, match="did not run the command"):
        hil_vm.run_in_vm(assets, "true", [], 30)


def test_run_in_vm_refuses_paths_vng_cannot_quote(
    fake_vm: Callable[[str], hil_vm.VmAssets], tmp_path: Path
) -> None:
    spaced = tmp_path / "with space"
    spaced.mkdir()
    with pytest.raises(hil_vm.VmUnavailableError, match="characters vng cannot pass"):
        hil_vm.run_in_vm(fake_vm("exit 0"), "true", [spaced], 30)


def test_the_plots_are_drawn_on_the_host_from_the_tier_s_logs(tmp_path: Path) -> None:
    """After the VM: a Fig. 10-style PNG per plotted candump log, and none for a log the run
    did not write."""
    log = tmp_path / "candump" / "fig10.log"
    log.parent.mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "rda.cli", "run", "--transport", "virtual", "--scenario", "fig10",
         "--duration", "2", "--quiet", "--log", str(log)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    written = hil.plot_logs(tmp_path)
    assert written == [tmp_path / "plots" / "fig10.png"]  # no fig9-restart log: skipped
    assert written[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_vm_path_writes_the_guest_s_bytecode_first(tmp_path: Path) -> None:
    """Before the boot, on the host: the tier's own collection, so every module the guest's
    pytest imports has its bytecode cached (the guest cannot write it)."""
    calls: list[tuple[Path, list[str]]] = []

    def warm(root: Path, args: Sequence[str]) -> tuple[float, str | None]:
        calls.append((root, list(args)))
        return 0.5, None

    def in_vm(*args: Any, **kwargs: Any) -> int:
        assert calls, "the bytecode must be written before the guest runs"
        return 0

    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=in_vm, warm_bytecode=warm)
    assert hil.execute(parse("--out", str(tmp_path / "out")), probes, {}) == 0
    assert calls == [(hil.repo_root(), hil.collect_args())]
    assert all(a in hil.pytest_argv(tmp_path, []) for a in hil.collect_args())


def test_the_vm_path_computes_the_offline_references_on_the_host_into_the_shared_out(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Before the boot, into the out folder the guest shares; a failure is reported on the
    prepare line and the tier still runs (the guest then computes them itself)."""
    calls: list[tuple[Path, Path]] = []

    def refs(root: Path, out: Path) -> tuple[float, str | None]:
        calls.append((root, out))
        return 0.4, "python -m tests.hil.references exited 1: boom"

    def in_vm(assets: Any, command: str, rwdirs: Sequence[Path], *a: Any, **kw: Any) -> int:
        assert calls, "the references must be computed before the guest runs"
        assert calls[0][1] in [Path(d) for d in rwdirs]  # where the guest can read them
        return 0

    out = tmp_path / "out"
    probes = vm_probes(
        prepare=lambda _: fake_assets(tmp_path), run_in_vm=in_vm, precompute_references=refs
    )
    assert hil.execute(parse("--out", str(out)), probes, {}) == 0
    assert calls == [(hil.repo_root(), out.resolve())]
    prepared = [line for line in capsys.readouterr().out.splitlines() if "prepared in" in line]
    assert len(prepared) == 1 and "0.4 s computing the offline references: " in prepared[0]
    assert "exited 1: boom" in prepared[0]


def test_precompute_references_reports_a_failed_run(tmp_path: Path) -> None:
    from tools.hil.precompute import precompute_references

    (tmp_path / "tests" / "hil").mkdir(parents=True)
    for init in ("tests/__init__.py", "tests/hil/__init__.py"):
        (tmp_path / init).write_text("")
    (tmp_path / "tests" / "hil" / "references.py").write_text("raise SystemExit('no refs')\n")
    seconds, problem = precompute_references(tmp_path, tmp_path / "out")
    assert seconds > 0 and problem is not None
    assert "exited 1" in problem and "no refs" in problem


def test_warm_bytecode_caches_modules_and_pytest_s_rewrites_despite_the_environment(
    tmp_path: Path,
) -> None:
    from tools.hil.bytecode import warm_bytecode

    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "__init__.py").write_text("")
    (tmp_path / "pkg" / "mod.py").write_text("X = 1\n")
    (tmp_path / "tests").mkdir()
    (tmp_path / "tests" / "test_x.py").write_text("def test_x():\n    assert 1 + 1 == 2\n")
    environ = {**os.environ, "PYTHONDONTWRITEBYTECODE": "1"}
    seconds, problem = warm_bytecode(tmp_path, ["tests", "-p", "no:cacheprovider"], environ)
    assert problem is None and seconds > 0
    assert list((tmp_path / "pkg" / "__pycache__").glob("mod.cpython-*.pyc"))
    assert list((tmp_path / "tests" / "__pycache__").glob("test_x.cpython-*-pytest-*.pyc"))

    (tmp_path / "tests" / "test_bad.py").write_text("def broken(:\n")
    _, problem = warm_bytecode(tmp_path, ["tests", "-p", "no:cacheprovider"], environ)
    assert problem is not None and "exited 2" in problem


def test_the_python_trees_are_shared_again_with_the_guest_s_cache_on(
    fake_vm: Callable[[str], hil_vm.VmAssets], tmp_path: Path
) -> None:
    """The Python installation, the venv and the checkout (the guest's start folder): each its
    own read-only 9p device, mounted over its own path with ``cache=loose`` before the command
    runs. The tier's out folder inside the checkout stays writable: it is bound aside first and
    back over the cached checkout after, and the command starts in the new mount."""
    checkout = tmp_path / "checkout"
    out = checkout / "out" / "hil"
    out.mkdir(parents=True)
    trees = hil_vm.cached_trees([out], also=[checkout])
    base, venv = Path(sys.base_prefix).resolve(), Path(sys.prefix).resolve()
    assert base in trees and checkout in trees
    assert venv in trees or base in (venv, *venv.parents)  # a venv inside the installation
    assert hil_vm.run_in_vm(fake_vm("exit 0"), f"pwd > {out}/pwd", [out], 30, cwd=checkout) == 0
    assert (out / "pwd").read_text().strip() == str(checkout)
    argv = (tmp_path / "bin" / "argv").read_text().splitlines()
    qemu = next(a for a in argv if a.startswith("--qemu-opts="))
    mounted = (tmp_path / "mounts").read_text().splitlines()
    nine_p = [m for m in mounted if m.startswith("-t 9p")]
    assert len(nine_p) == len(trees) >= 2
    for i, tree in enumerate(trees):
        assert f"local,id=rdatree{i},path={tree},security_model=none,readonly=on" in qemu
        assert f"virtio-9p-pci,fsdev=rdatree{i},mount_tag=rdatree{i}" in qemu
        assert nine_p[i].endswith(f"cache=loose,ro rdatree{i} {tree}")
    i = trees.index(checkout)
    at = mounted.index(nine_p[i])
    keep = tmp_path / "cache" / "run" / f"keep-{os.getpid()}" / f"{i}-0"
    assert mounted[at - 1] == f"--bind {out} {keep}"  # aside, before the checkout's mount
    assert mounted[at + 1] == f"--bind {keep} {out}"  # and back over it
    assert not keep.parent.exists()  # the mount points are removed after the run


def test_a_tree_inside_a_writable_folder_is_not_cached_and_nested_trees_share_once() -> None:
    venv = Path(sys.prefix).resolve()
    assert venv not in hil_vm.cached_trees([venv.parent])
    assert venv not in hil_vm.cached_trees([venv])
    assert hil_vm.cached_trees([], also=[venv, venv.parent]).count(venv.parent) == 1
    assert venv not in hil_vm.cached_trees([], also=[venv.parent])  # the outer carries it
    assert hil_vm.cached_shares([]) == ([], "")
    with pytest.raises(ValueError, match="keep folder"):
        hil_vm.cached_shares([venv.parent], [venv / "out"])


def test_a_python_in_a_system_folder_is_not_mounted_over(monkeypatch: pytest.MonkeyPatch) -> None:
    """A distribution's Python lives in /usr, which the guest's system needs as vng set it up."""
    monkeypatch.setattr(sys, "base_prefix", "/usr")
    monkeypatch.setattr(sys, "prefix", "/usr")
    assert hil_vm.cached_trees([]) == []


def test_a_long_command_reaches_the_guest_through_a_file(
    fake_vm: Callable[[str], hil_vm.VmAssets], tmp_path: Path
) -> None:
    """vng puts --exec on the kernel's command line (2 KiB, base64): the command itself goes
    in a script file of the shared run folder, whatever its length, and the file is removed."""
    out = tmp_path / "out"
    out.mkdir()
    command = f"echo {'x' * 5000} > {out}/long"
    assert hil_vm.run_in_vm(fake_vm("exit 0"), command, [out], 30) == 0
    assert (out / "long").read_text() == "x" * 5000 + "\n"
    argv = (tmp_path / "bin" / "argv").read_text().splitlines()
    exec_arg = argv[argv.index("--exec") + 1]
    assert len(exec_arg) < 200 and exec_arg.startswith("sh ")
    assert not list((tmp_path / "cache" / "run").glob("command-*.sh"))


# -- the artefacts' checks, on the host after the runs ---------------------------------------


def test_the_logs_are_checked_on_the_host_after_the_vm(tmp_path: Path) -> None:
    in_vm, checks = Recorder(rc=0), Recorder(rc=0)
    out = tmp_path / "out"
    stale = out / "runs" / "fig10"
    stale.mkdir(parents=True)
    (stale / "run.json").write_text("{}")  # an earlier tier's record

    def guest(*args: Any, **kwargs: Any) -> int:
        assert not stale.exists(), "an earlier tier's records must be gone before the runs"
        return in_vm(*args, **kwargs)

    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=guest,
                       run_log_checks=checks)  # fmt: skip
    args = parse("--out", str(out), "--pytest-args", "-k fig10")
    assert hil.execute(args, probes, {"CI": "true"}) == 0
    _, command, _, _ = in_vm.args
    assert f"--ignore {hil.LOG_TEST_DIR}" in command  # never in the guest
    (argv,) = checks.args
    assert argv[:6] == [sys.executable, "-m", "pytest", "-m", "hil", hil.LOG_TEST_DIR]
    assert argv[-2:] == ["-k", "fig10"]
    assert ["--junitxml", str(out / "report-logs.xml")] == argv[argv.index("--junitxml") :][:2]
    assert checks.kwargs["env"]["RDA_HIL_ARTEFACTS"] == str(out)
    assert checks.kwargs["env"]["CI"] == "true"
    assert checks.kwargs["cwd"] == hil.repo_root()
    assert checks.kwargs["log_path"] == out / "pytest-logs.log"


@pytest.mark.parametrize(
    ("guest_rc", "checks_rc", "expected"),
    [(0, 1, 1), (1, 0, 1), (2, 1, 2), (0, hil.NO_TESTS_COLLECTED, 0)],
)
def test_a_failed_check_of_the_logs_fails_the_tier(
    tmp_path: Path, guest_rc: int, checks_rc: int, expected: int
) -> None:
    """The checks run after a failed guest too (what finished is still checked); a ``-k``
    that selects none of them is no failure."""
    checks = Recorder(rc=checks_rc)
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=Recorder(rc=guest_rc),
                       run_log_checks=checks)  # fmt: skip
    assert hil.execute(parse("--out", str(tmp_path)), probes, {"CI": "true"}) == expected
    assert checks.args, "the logs' checks must run"


def test_no_log_checks_when_the_guest_ran_no_test(tmp_path: Path) -> None:
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path),
                       run_in_vm=Recorder(rc=hil.NO_TESTS_COLLECTED),
                       run_log_checks=never)  # fmt: skip
    assert hil.execute(parse("--out", str(tmp_path)), probes, {"CI": "true"}) == (
        hil.NO_TESTS_COLLECTED
    )


def test_the_checks_of_the_logs_skip_outside_the_tier() -> None:
    """Run by a plain ``pytest -m hil``, with no artefacts named, they skip; none fails."""
    env = {k: v for k, v in os.environ.items() if k != "RDA_HIL_ARTEFACTS"}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hil",
         hil.LOG_TEST_DIR, "-rs"],
        cwd=hil.repo_root(), env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-2000:]
    assert " skipped" in done.stdout and "failed" not in done.stdout
    assert "`rda hil` runs them after its runs" in done.stdout


def test_a_run_without_its_record_fails_its_checks(tmp_path: Path) -> None:
    """Under ``rda hil`` (``RDA_HIL_ARTEFACTS`` set) a run that left no record fails, naming it."""
    env = {**os.environ, "RDA_HIL_ARTEFACTS": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hil",
         hil.LOG_TEST_DIR, "-k", "e2e and fig9"],
        cwd=hil.repo_root(), env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 1, done.stdout[-2000:]
    assert "no record of the run 'fig9'" in done.stdout


def test_a_hang_in_the_checks_of_the_logs_fails_with_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    checks = Recorder(exc=hil_vm.HilTimeoutError("pytest ran longer than 5 s and was stopped"))
    probes = vm_probes(prepare=lambda _: fake_assets(tmp_path), run_in_vm=Recorder(rc=0),
                       run_log_checks=checks)  # fmt: skip
    assert hil.execute(parse("--out", str(tmp_path)), probes, {}) == 1
    err = capsys.readouterr().err
    assert "HIL tier failed: the checks of the logs: pytest ran longer" in err
    assert "Traceback" not in err


def test_the_help_explains_itself_in_a_checkout_and_outside_one(tmp_path: Path) -> None:
    """In a checkout it showed the module's reST (``rda hil``, :mod:`tools.hil.vm`); outside
    one it showed only "usage: rda hil [-h]"."""
    root = Path(__file__).resolve().parents[1]
    inside = subprocess.run(
        [sys.executable, "-m", "rda.cli", "hil", "--help"], cwd=root,
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert inside.returncode == 0, inside.stderr
    assert "--workers" in inside.stdout and "run the tests marked hil" in inside.stdout
    assert "``" not in inside.stdout and ":mod:" not in inside.stdout
    env = {**os.environ, "PYTHONPATH": str(root)}
    outside = subprocess.run(
        [sys.executable, "-m", "rda.cli", "hil", "--help"], cwd=tmp_path,
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert outside.returncode == 0, outside.stderr
    assert "It runs from a checkout of the project" in " ".join(outside.stdout.split())
