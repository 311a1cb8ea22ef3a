"""A real SocketCAN ``vcan0`` for the HIL tier: on the host when it has one, else in a VM.

The machines this project runs on (CI's included) have kernels built without CAN. A Debian
kernel, which has ``vcan`` as a module, is booted under QEMU with virtme-ng instead: the guest
shares the host's root filesystem as a copy-on-write overlay, so the project's venv and tests
run there unchanged, and the kernel's modules are copied from the cache into the guest's own
``/lib/modules`` at boot (never into the host's). Needs ``vng --disable-kvm``: nested KVM
hangs at boot on these machines.

:func:`prepare` fetches what the VM needs, once, into a cache; :func:`run_in_vm` boots it and
runs one shell command next to a fresh ``vcan0``. :func:`run_streamed` runs a command on the
host with the same output, timeout and cleanup handling.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import platform
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from rda_base.errors import RdaError, StartupError

#: Debian package -> a command it provides; both must be there for the package to count
HOST_PACKAGES: dict[str, str] = {
    "qemu-system-x86": "qemu-system-x86_64",
    "busybox-static": "busybox",  # virtme-ng builds its initramfs with it
    "udev": "udevadm",  # without it vng hides the guest's output and always exits 255
    "kmod": "depmod",
    "can-utils": "candump",
}
KERNEL_META_PACKAGE = "linux-image-amd64"
VNG_REQUIREMENT = "virtme-ng==1.42"
#: Python + numpy + scipy + matplotlib inside the guest; vng's default of 1G is tight
GUEST_MEMORY = "2G"
#: the guest's SocketCAN channels by default: one per parallel pytest worker of ``rda hil``
GUEST_CHANNELS: tuple[str, ...] = ("vcan0", "vcan1")
#: the guest command exits with this when a vcan channel could not be set up
SETUP_FAILED = 97

_SBIN = ("/usr/local/sbin", "/usr/sbin", "/sbin")
#: vng pastes paths unquoted into a shell command line, so only these characters are safe
_SAFE_PATH = re.compile(r"^[A-Za-z0-9._/+,@:-]+$")
_IFF_UP = 0x1

Progress = Callable[[str], None]


class VmUnavailableError(StartupError):
    """The VM cannot be prepared or started here; the message is the one-line reason."""


class HilTimeoutError(RdaError, TimeoutError):
    """The command ran longer than its timeout and was stopped."""


@dataclass(frozen=True)
class VmAssets:
    """What :func:`prepare` made ready: a kernel with CAN modules and the ``vng`` launcher."""

    cache_dir: Path
    kernel_version: str
    vmlinuz: Path
    vng: Path


def default_cache_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """``$RDA_HIL_CACHE``, else ``~/.cache/rda-hil``."""
    return Path(environ.get("RDA_HIL_CACHE") or "~/.cache/rda-hil").expanduser()


def _print_progress(line: str) -> None:
    print(f"hil: {line}", flush=True)


# -- the host ------------------------------------------------------------------------------


def host_has_vcan(channel: str = "vcan0") -> bool:
    """Whether ``channel`` exists, is up, and an ``AF_CAN`` raw socket can bind to it."""
    try:
        flags = int(Path(f"/sys/class/net/{channel}/flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return False
    if not flags & _IFF_UP:
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except (OSError, AttributeError):  # AttributeError: this Python has no AF_CAN
        return False
    return True


def try_create_vcan(channel: str = "vcan0") -> bool:
    """Create and bring up ``channel`` on a Linux host that has the vcan module; never raises.

    Only tried as root. Returns whether ``channel`` is usable afterwards.
    """
    if host_has_vcan(channel):
        return True
    if sys.platform != "linux" or os.geteuid() != 0 or _which("ip") is None:
        return False
    steps = (
        ["modprobe", "vcan"],
        ["ip", "link", "add", "dev", channel, "type", "vcan"],
        ["ip", "link", "set", "up", channel],
    )
    for argv in steps:
        exe = _which(argv[0])
        if exe is None:
            continue
        with contextlib.suppress(OSError, subprocess.SubprocessError):
            subprocess.run(
                [exe, *argv[1:]],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                timeout=10,
                check=False,
            )
    return host_has_vcan(channel)


def _which(name: str) -> str | None:
    """``shutil.which`` on ``$PATH`` plus the sbin folders, which a non-root PATH lacks."""
    path = os.environ.get("PATH", "")
    return shutil.which(name, path=os.pathsep.join([path, *_SBIN]) if path else None)


# -- prepare -------------------------------------------------------------------------------


def prepare(
    cache_dir: Path | None = None,
    *,
    install: bool | None = None,
    progress: Progress = _print_progress,
) -> VmAssets:
    """Make the VM ready to boot, doing only what is not done yet.

    Parameters
    ----------
    cache_dir
        Where the kernel and logs are kept; :func:`default_cache_dir` if None.
    install
        Whether missing pieces may be installed (apt-get, pip). None means
        "unless ``$RDA_HIL_NO_INSTALL`` is set". When False, anything missing is a
        :class:`VmUnavailableError`.
    progress
        Called with one short line per step.

    Raises
    ------
    VmUnavailableError
        When a piece is missing and cannot be installed here; the message says which and why.
    """
    cache = (cache_dir or default_cache_dir()).expanduser().resolve()
    if install is None:
        install = not os.environ.get("RDA_HIL_NO_INSTALL")
    if sys.platform != "linux" or platform.machine() != "x86_64":
        raise VmUnavailableError(
            f"the HIL VM needs an x86_64 Linux host, but this is {sys.platform}/"
            f"{platform.machine()}"
        )
    _require_safe_path(cache, "the HIL cache folder")
    cache.mkdir(parents=True, exist_ok=True)
    apt = _Apt(cache / "prepare.log", install)
    with _locked(cache / ".lock"):
        _ensure_host_packages(apt, progress)
        version, vmlinuz = _ensure_kernel(apt, cache, progress)
        _ensure_modules(apt, cache, version, progress)
        vng = _ensure_vng(apt, progress)
    return VmAssets(cache_dir=cache, kernel_version=version, vmlinuz=vmlinuz, vng=vng)


class _Apt:
    """Runs the install commands quietly into one log; ``apt-get update`` at most once."""

    def __init__(self, log_path: Path, install: bool) -> None:
        self.log_path = log_path
        self.install = install
        self._updated = False

    def need(self, what: str) -> None:
        """Raise unless installing is allowed, as root."""
        if not self.install:
            raise VmUnavailableError(f"{what}, and installing is off (RDA_HIL_NO_INSTALL)")
        if os.geteuid() != 0:
            raise VmUnavailableError(f"{what}, and installing it needs root")

    def run(self, argv: Sequence[str], cwd: Path | None = None) -> str:
        exe = _which(argv[0])
        if exe is None:
            raise VmUnavailableError(f"`{argv[0]}` is not on PATH")
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        with self.log_path.open("a") as log:
            log.write(f"$ {shlex.join(argv)}\n")
            log.flush()
            proc = subprocess.run(
                [exe, *argv[1:]],
                cwd=cwd,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
                check=False,
            )
            log.write(proc.stdout)
        if proc.returncode != 0:
            last = (proc.stdout.strip().splitlines() or ["(no output)"])[-1]
            raise VmUnavailableError(
                f"`{shlex.join(argv)}` failed with exit {proc.returncode}: {last} "
                f"(log: {self.log_path})"
            )
        return proc.stdout

    def update(self) -> None:
        if not self._updated:
            self.run(["apt-get", "update"])
            self._updated = True


def _package_installed(package: str, command: str) -> bool:
    if _which(command) is None:
        return False
    dpkg = _which("dpkg-query")
    if dpkg is None:  # not Debian: the command being there is all we can check
        return True
    proc = subprocess.run(
        [dpkg, "-W", "-f=${Status}", package],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        check=False,
    )
    return proc.stdout.strip() == "install ok installed"


def _ensure_host_packages(apt: _Apt, progress: Progress) -> None:
    missing = [pkg for pkg, cmd in HOST_PACKAGES.items() if not _package_installed(pkg, cmd)]
    if not missing:
        progress("host packages: already installed")
        return
    apt.need(f"host packages {' '.join(missing)} are missing")
    progress(f"host packages: installing {' '.join(missing)} (apt-get)")
    apt.update()
    apt.run(["apt-get", "install", "-y", "--no-install-recommends", *missing])
    still = [pkg for pkg in missing if not _package_installed(pkg, HOST_PACKAGES[pkg])]
    if still:
        raise VmUnavailableError(f"apt-get ran, but {' '.join(still)} are still missing")


def _kernel_package(apt: _Apt) -> str:
    """The versioned image package that ``linux-image-amd64`` depends on right now."""

    def ask() -> str | None:
        try:
            out = apt.run(["apt-cache", "depends", KERNEL_META_PACKAGE])
        except VmUnavailableError:
            return None
        names = re.findall(r"Depends:\s*(linux-image-\S+)", out)
        return names[0] if names else None

    name = ask()
    if name is None:  # a fresh machine's apt lists may be empty
        apt.update()
        name = ask()
    if name is None:
        raise VmUnavailableError(f"apt-cache knows no package that {KERNEL_META_PACKAGE} needs")
    return name


def _ensure_kernel(apt: _Apt, cache: Path, progress: Progress) -> tuple[str, Path]:
    stamp = cache / "kernel.stamp"  # "<version>\n" once the image is extracted
    if stamp.is_file():
        version = stamp.read_text().strip()
        vmlinuz = cache / "kernel" / version / "boot" / f"vmlinuz-{version}"
        if vmlinuz.is_file():
            progress(f"kernel {version}: cached in {cache}")
            return version, vmlinuz
    if not apt.install:
        raise VmUnavailableError(
            f"no kernel in {cache}, and downloading is off (RDA_HIL_NO_INSTALL)"
        )
    package = _kernel_package(apt)
    version = package.removeprefix("linux-image-")
    progress(f"kernel {version}: downloading {package} into {cache}")
    target = cache / "kernel" / version
    with tempfile.TemporaryDirectory(dir=cache) as tmp:
        apt.run(["apt-get", "download", package], cwd=Path(tmp))
        debs = sorted(Path(tmp).glob(f"{package}_*.deb"))
        if not debs:
            raise VmUnavailableError(f"apt-get download left no {package}_*.deb")
        tree = Path(tmp) / "tree"
        apt.run(["dpkg-deb", "-x", str(debs[0]), str(tree)])
        if target.exists():
            shutil.rmtree(target)
        target.parent.mkdir(parents=True, exist_ok=True)
        tree.rename(target)  # whole or not at all: an interrupted download leaves no half tree
    vmlinuz = target / "boot" / f"vmlinuz-{version}"
    if not vmlinuz.is_file():
        raise VmUnavailableError(f"{package} has no boot/vmlinuz-{version}")
    stamp.write_text(f"{version}\n")
    return version, vmlinuz


def _ensure_modules(apt: _Apt, cache: Path, version: str, progress: Progress) -> None:
    """The kernel's modules stay in the cache, where virtme-ng finds them next to the kernel
    image and maps them to the guest's ``/lib/modules/<version>``; ``depmod -b`` indexes them
    there once. Nothing is written to the host's system folders."""
    src = guest_modules_dir(cache, version)
    if not _has_vcan_module(src):
        raise VmUnavailableError(f"kernel {version} has no vcan module under {src}")
    if (src / "modules.dep").is_file():
        progress(f"modules: {src} (indexed; virtme-ng maps it into the guest)")
        return
    progress(f"modules: depmod -b {cache / 'kernel' / version} {version}")
    apt.run(["depmod", "-b", str(cache / "kernel" / version), version])


def guest_modules_dir(cache: Path, version: str) -> Path:
    """Where the cache keeps kernel ``version``'s ``lib/modules/<version>``."""
    return cache / "kernel" / version / "lib" / "modules" / version


def _has_vcan_module(modules: Path) -> bool:
    return any((modules / "kernel" / "drivers" / "net" / "can").glob("vcan.ko*"))


def _ensure_vng(apt: _Apt, progress: Progress) -> Path:
    bin_dir = Path(sys.executable).parent
    found = bin_dir / "vng" if (bin_dir / "vng").is_file() else None
    if found is None and (on_path := shutil.which("vng")) is not None:
        found = Path(on_path)
    if found is not None:
        progress(f"virtme-ng: {found}")
        return found
    if not apt.install:
        raise VmUnavailableError("`vng` is missing, and installing is off (RDA_HIL_NO_INSTALL)")
    progress(f"virtme-ng: installing {VNG_REQUIREMENT} into {sys.prefix} (pip)")
    pip = [sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check"]
    try:
        apt.run([*pip, VNG_REQUIREMENT])
    except VmUnavailableError:  # the pin is not on this index: take what there is
        apt.run([*pip, VNG_REQUIREMENT.partition("==")[0]])
    if not (bin_dir / "vng").is_file():
        raise VmUnavailableError(f"pip installed virtme-ng, but there is no {bin_dir / 'vng'}")
    return bin_dir / "vng"


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    """One prepare at a time per cache, so two parallel runs don't extract into each other."""
    with path.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _require_safe_path(path: Path, what: str) -> None:
    if not _SAFE_PATH.match(str(path)):
        raise VmUnavailableError(
            f"{what} {str(path)!r} has characters vng cannot pass (spaces, quotes, '=')"
        )


# -- run -----------------------------------------------------------------------------------


def run_in_vm(
    assets: VmAssets,
    command: str,
    rwdirs: Sequence[Path],
    timeout_s: float,
    *,
    cwd: Path | None = None,
    env: Mapping[str, str] | None = None,
    log_path: Path | None = None,
    memory: str = GUEST_MEMORY,
    channels: Sequence[str] = ("vcan0",),
) -> int:
    """Boot the kernel, bring up the vcan ``channels``, run ``command`` (POSIX sh) and power
    off.

    The guest sees the host's filesystem read-only, except ``rwdirs``; it starts in ``cwd``
    (default: the current folder), with ``env`` set for ``command`` only.

    Returns
    -------
    int
        The exit status of ``command`` in the guest.

    Raises
    ------
    VmUnavailableError
        When the VM did not boot, or ``vcan0`` could not be set up in it.
    HilTimeoutError
        When it ran longer than ``timeout_s``; the VM has been killed.
    """
    run_dir = assets.cache_dir / "run"
    run_dir.mkdir(parents=True, exist_ok=True)
    status = run_dir / f"status-{os.getpid()}"
    status.unlink(missing_ok=True)
    shared = [run_dir, *(Path(d).resolve() for d in rwdirs)]
    for d in shared:
        _require_safe_path(d, "the shared folder")
    # the guest's home and start folder are read-only: give it caches that last, or matplotlib
    # rebuilds its font cache in every process (about 20 s each under emulation), and
    # hypothesis warns that it has no writable .hypothesis folder
    caches = {
        "XDG_CACHE_HOME": run_dir / "xdg-cache",
        "MPLCONFIGDIR": run_dir / "matplotlib",
        "HYPOTHESIS_STORAGE_DIRECTORY": run_dir / "hypothesis",
    }
    for d in caches.values():
        d.mkdir(exist_ok=True)
    guest_env = {**{k: str(v) for k, v in caches.items()}, **(env or {})}
    exports = "".join(f"export {_env_name(k)}={shlex.quote(v)}; " for k, v in guest_env.items())
    quoted_status = shlex.quote(str(status))
    setup = vcan_setup(channels)
    start_in = (cwd or Path.cwd()).resolve()
    trees = cached_trees(shared, also=[start_in])
    keep = run_dir / f"keep-{os.getpid()}"
    for pairs in set_aside(trees, shared, keep):
        for _, aside in pairs:
            aside.mkdir(parents=True, exist_ok=True)
    qemu, mounts = cached_shares(trees, shared, keep)
    # back into the start folder through the new mounts: the shell still sits in the old one
    again = f"; cd {shlex.quote(str(start_in))}" if any(
        t == start_in or t in start_in.parents for t in trees
    ) else ""  # fmt: skip
    script = (
        f"{mounts + again + '; ' if mounts else ''}"
        f"if ! {{ {setup}; }}; then echo setup > {quoted_status}; exit {SETUP_FAILED}; fi; "
        f"{exports}( {command} ); rc=$?; echo $rc > {quoted_status}; exit $rc"
    )
    argv = [str(assets.vng), "--disable-kvm", "--memory", memory]
    for d in shared:
        argv += ["--rwdir", str(d)]
    if qemu:
        argv.append("--qemu-opts=" + " ".join(qemu))
    # The script goes in a file of the shared run folder: vng passes --exec on the kernel's
    # command line (base64), whose 2 KiB a long command overflows, and then nothing runs.
    script_path = run_dir / f"command-{os.getpid()}.sh"
    script_path.write_text(script + "\n")
    argv += ["--run", str(assets.vmlinuz), "--exec", f"sh {shlex.quote(str(script_path))}"]
    # vng starts `virtme-run` by name through a shell, so the venv's bin must be on PATH
    host_env = dict(os.environ)
    host_env["PATH"] = os.pathsep.join([str(assets.vng.parent), host_env.get("PATH", "")])
    try:
        vng_rc = run_streamed(argv, cwd=cwd, env=host_env, timeout_s=timeout_s, log_path=log_path)
    finally:
        script_path.unlink(missing_ok=True)
        shutil.rmtree(keep, ignore_errors=True)  # empty folders: mount points in the guest
    try:
        outcome = status.read_text().strip()
    except OSError:
        raise VmUnavailableError(
            f"the VM did not run the command (vng exited {vng_rc}; see the output above)"
        ) from None
    finally:
        status.unlink(missing_ok=True)
    if outcome == "setup":
        raise VmUnavailableError(
            f"{', '.join(channels)} could not be set up in the guest "
            f"(kernel {assets.kernel_version})"
        )
    return int(outcome)


#: folders the guest's system lives in (vng overlays several of them): never mounted over
_SYSTEM_TREES: frozenset[Path] = frozenset(
    Path(p) for p in ("/", "/usr", "/usr/local", "/etc", "/lib", "/opt", "/srv", "/var", "/home",
                      "/tmp", "/root")
)  # fmt: skip


def cached_trees(rwdirs: Sequence[Path], also: Sequence[Path] = ()) -> list[Path]:
    """The trees the guest reads most and never writes, to share again with its page cache on:
    the Python installation, the venv this process runs in, and ``also`` (the checkout).

    Through vng's root share every ``stat`` crosses to QEMU's 9p server; under emulation that
    took ~5 ms, and each import does several (``import numpy``: 9 s). The same tree shared
    with ``cache=loose`` answered the first ``stat`` in 1.4 ms and the next ones from the
    guest's cache in 0.04 ms (``import numpy``: 3.6-4.1 s; the tier's pytest collection, with
    the bytecode: 30-33 s -> 11-23 s). Loose caching is right for a tree nobody changes while
    the guest runs. A tree inside one of ``rwdirs`` is left out (it must stay writable; one
    that holds a writable folder is kept, and :func:`cached_shares` puts the folder back over
    it), as are a path QEMU's option syntax cannot carry (a comma) and a system folder the
    guest itself needs; of two nested trees, the outer one carries both."""
    writable = [Path(d).resolve() for d in rwdirs]
    candidates: list[Path] = []
    for tree in (p.resolve() for p in (Path(sys.base_prefix), Path(sys.prefix), *also)):
        if not tree.is_dir() or "," in str(tree) or not _SAFE_PATH.match(str(tree)):
            continue
        if tree in _SYSTEM_TREES:  # e.g. a distribution's Python in /usr: the guest's own
            continue
        if any(r == tree or r in tree.parents for r in writable):
            continue
        if tree not in candidates:
            candidates.append(tree)
    return [t for t in candidates if not any(o in t.parents for o in candidates)]


def cached_shares(
    trees: Sequence[Path], rwdirs: Sequence[Path] = (), keep: Path | None = None
) -> tuple[list[str], str]:
    """QEMU's arguments for read-only 9p devices of ``trees``, and the guest's shell command
    that mounts each over its own path with ``cache=loose``.

    A writable folder inside a tree (the tier's out folder inside the checkout) is first bound
    to a folder of its own under ``keep`` (which must exist, one ``keep/<tree>-<folder>`` per
    pair), and bound back over the cached tree after it is mounted. A failed mount only warns:
    the root share still serves the files, and a tree whose writable folder could not be put
    aside is not mounted."""
    qemu: list[str] = []
    mounts: list[str] = []
    held = set_aside(trees, rwdirs, keep)
    for i, tree in enumerate(trees):
        tag = f"rdatree{i}"
        qemu += [
            "-fsdev", f"local,id={tag},path={tree},security_model=none,readonly=on",
            "-device", f"virtio-9p-pci,fsdev={tag},mount_tag={tag}",
        ]  # fmt: skip
        where = shlex.quote(str(tree))
        warn = f"echo 'hil: {tag}: no cached mount of {tree}' >&2"
        mount = (
            f"mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000,cache=loose,ro "
            f"{tag} {where}"
        )
        aside = [(shlex.quote(str(r)), shlex.quote(str(k))) for r, k in held[i]]
        put_aside = " && ".join(f"mount --bind {r} {k}" for r, k in aside)
        put_back = "; ".join(
            f"mount --bind {k} {r} || echo 'hil: {r} is not writable' >&2" for r, k in aside
        )
        if aside:
            mounts.append(
                f"if {put_aside}; then if {mount}; then {put_back}; else {warn}; fi; "
                f"else {warn}; fi"
            )
        else:
            mounts.append(f"{mount} || {warn}")
    return qemu, "; ".join(mounts)


def set_aside(
    trees: Sequence[Path], rwdirs: Sequence[Path], keep: Path | None
) -> list[list[tuple[Path, Path]]]:
    """For each of ``trees``, the writable folders inside it, each with the folder under
    ``keep`` it is bound to while the tree is mounted (``keep/<tree>-<folder>``)."""
    writable = [Path(d).resolve() for d in rwdirs]
    out: list[list[tuple[Path, Path]]] = []
    for i, tree in enumerate(trees):
        held = [r for r in writable if tree in r.parents]
        if held and keep is None:
            raise ValueError(f"expected a keep folder for the writable folders inside {tree}")
        out.append([(r, keep / f"{i}-{j}") for j, r in enumerate(held)] if keep else [])
    return out


def vcan_setup(channels: Sequence[str]) -> str:
    """The guest's shell command that loads ``vcan`` and brings up each of ``channels``."""
    if not channels:
        raise ValueError("expected at least one vcan channel")
    steps = ["modprobe vcan"]
    for channel in channels:
        if not re.fullmatch(r"vcan[0-9]+", channel):
            raise ValueError(f"expected a channel named vcanN, but got {channel!r}")
        steps += [f"ip link add dev {channel} type vcan", f"ip link set up {channel}"]
    return " && ".join(steps)


def _env_name(name: str) -> str:
    if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
        raise ValueError(f"expected an environment variable name, but got {name!r}")
    return name


def run_streamed(
    argv: Sequence[str],
    *,
    cwd: Path | None = None,
    env: Mapping[str, str] | None = None,
    timeout_s: float,
    log_path: Path | None = None,
) -> int:
    """Run ``argv``, copying its output to stdout (and ``log_path``) as it comes.

    It runs in its own process group, and the whole group is killed when it returns, times
    out, or is interrupted, so nothing it started outlives it.
    """
    log = log_path.open("wb") if log_path is not None else None
    try:
        proc = subprocess.Popen(
            list(argv),
            cwd=cwd,
            env=None if env is None else dict(env),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    except OSError as exc:
        if log is not None:
            log.close()
        raise StartupError(f"cannot start {argv[0]}: {exc}") from exc
    assert proc.stdout is not None
    pump = threading.Thread(target=_pump, args=(proc.stdout, log), daemon=True)
    pump.start()
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        raise HilTimeoutError(
            f"{Path(argv[0]).name} ran longer than {timeout_s:.0f} s and was stopped"
        ) from None
    finally:
        _kill_group(proc)
        pump.join(timeout=5)
        proc.stdout.close()
        if log is not None:
            log.close()


def _pump(source: BinaryIO, log: BinaryIO | None) -> None:
    out = sys.stdout.buffer
    with contextlib.suppress(OSError, ValueError):
        while chunk := os.read(source.fileno(), 65536):
            out.write(chunk)
            out.flush()
            if log is not None:
                log.write(chunk)


def _kill_group(proc: subprocess.Popen[bytes]) -> None:
    """SIGTERM the process group, then SIGKILL whatever is left of it after a grace time."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            break
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=0.05)
            if proc.returncode is not None and not _group_alive(proc.pid):
                return
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=5)


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except (ProcessLookupError, PermissionError):
        return False
    return True
