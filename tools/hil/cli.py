"""``rda hil``: run the tests marked ``hil`` on a real SocketCAN ``vcan0``.

On a host that has ``vcan0`` (or can make one) pytest runs right there. Otherwise a Debian
kernel is booted under QEMU (see :mod:`tools.hil.vm`) and the same pytest runs inside it.
Either way ``--workers`` pytest-xdist workers run in parallel, each on its own channel
(``vcan0``, ``vcan1``, ...; the guest brings them all up), each taking one lane of runs
balanced on their measured costs (``tests/hil/conftest.py``), the tests of one run on one
worker.

Before the boot it writes, on the host, the bytecode the guest would otherwise compile in
each process (``__pycache__`` in the checkout, pytest's rewritten test modules), and the
offline loop the runs are compared with (``OUT/references.npz``, used in the guest only for
the same code); the guest reads the Python installation, the venv and the checkout through
their own cached, read-only mounts (the out folder stays writable).

After the runs, the checks that need only what they left (each run's candump log and record:
frame rates, E2E of every frame, completeness, the log summaries, the replay of ``rda run``'s
log) run here on the host, from ``tests/hil/logs`` (``OUT/report-logs.xml``,
``OUT/pytest-logs.log``); either phase failing fails the tier.

When the VM cannot be had, CI (``CI=true``) fails with the reason; on a developer's machine
the tier is skipped with one line, and the exit status is 0.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import shutil
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rda_base.errors import UsageError
from tools.hil import vm as hil_vm
from tools.hil.bytecode import warm_bytecode
from tools.hil.precompute import precompute_references

CHANNEL = "vcan0"
TEST_DIR = "tests/hil"
#: the checks of the runs' artefacts, run on the host after the runs (never in the guest)
LOG_TEST_DIR = "tests/hil/logs"
DEFAULT_TIMEOUT_S = 1800.0  # CI's whole run has 90 min; a cold prepare + boot takes minutes
NO_TESTS_COLLECTED = 5  # pytest.ExitCode.NO_TESTS_COLLECTED
_GUEST_PATH = "/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin"


@dataclass(frozen=True)
class Probes:
    """What ``rda hil`` asks of the machine. Tests pass fakes; the defaults are the real ones."""

    host_has_vcan: Callable[[str], bool] = hil_vm.host_has_vcan
    try_create_vcan: Callable[[str], bool] = hil_vm.try_create_vcan
    prepare: Callable[[Path], hil_vm.VmAssets] = hil_vm.prepare
    #: (argv, cwd, env, timeout_s, log_path) -> exit status
    run_on_host: Callable[..., int] = hil_vm.run_streamed
    #: (assets, command, rwdirs, timeout_s, cwd, env, log_path) -> exit status
    run_in_vm: Callable[..., int] = hil_vm.run_in_vm
    #: (argv, cwd, env, timeout_s, log_path) -> exit status: the artefacts' checks, on the host
    run_log_checks: Callable[..., int] = hil_vm.run_streamed
    #: (root, collect_args) -> (seconds, problem or None): the guest's bytecode, on the host
    warm_bytecode: Callable[[Path, Sequence[str]], tuple[float, str | None]] = warm_bytecode
    #: (root, out) -> (seconds, problem or None): the runs' offline references, on the host
    precompute_references: Callable[[Path, Path], tuple[float, str | None]] = precompute_references


def plain_text(doc: str) -> str:
    """A docstring as ``--help`` shows it: without reST's markup (````x````, ``:mod:`x```)."""
    import re

    return re.sub(r"``([^`]+)``", r"\1", re.sub(r":[a-z]+:`([^`]+)`", r"\1", doc))


def add_subparser(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "hil",
        help="run the HIL tests on a real SocketCAN vcan0 (in a VM when the host has none)",
        description=plain_text(__doc__ or ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("out/hil"),
        help="folder for report.xml, pytest.log (the runs), report-logs.xml, pytest-logs.log"
        " (their logs' checks), candump logs and plots (default: %(default)s)",
    )
    parser.add_argument(
        "--cache",
        type=Path,
        default=None,
        help="folder for the VM's kernel (default: $RDA_HIL_CACHE or ~/.cache/rda-hil)",
    )
    parser.add_argument(
        "--no-vm", action="store_true", help="insist on the host's vcan0: fail if it has none"
    )
    parser.add_argument(
        "--pytest-args",
        default="",
        metavar="ARGS",
        help='extra pytest arguments, one shell-quoted string, e.g. "-k smoke -x"',
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=len(hil_vm.GUEST_CHANNELS),
        metavar="N",
        help="pytest workers in parallel, each on its own channel vcan0..vcanN-1 (pytest-xdist;"
        " the VM has one CPU per host core; on a host, as many as it has or can make)"
        " (default: %(default)s)",
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        metavar="SECONDS",
        help="stop everything after this long (default: %(default)s)",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    return execute(args, Probes(), os.environ)


def is_ci(environ: Mapping[str, str]) -> bool:
    return environ.get("CI", "").strip().lower() in {"true", "1", "yes"}


def repo_root() -> Path:
    """The checkout this package was imported from: the guest boots with it as cwd."""
    return Path(__file__).resolve().parents[2]


def pytest_argv(out: Path, extra: Sequence[str], workers: int = 1) -> list[str]:
    """pytest on the tier; with ``workers`` > 1, that many pytest-xdist workers, each taking
    one lane of runs (``--dist loadgroup``: ``tests/hil/conftest.py`` turns the tests'
    ``hil_run`` marks into one ``xdist_group`` per lane, balanced on the runs' measured
    costs)."""
    parallel = ["-n", str(workers), "--dist", "loadgroup"] if workers > 1 else []
    return [
        sys.executable, "-m", "pytest", *collect_args(), "-v",
        *parallel,
        "--junitxml", str(out / "report.xml"),
        *extra,
    ]  # fmt: skip


def collect_args() -> list[str]:
    """What the tier's pytest collects, for :func:`tools.hil.bytecode.warm_bytecode`."""
    # no cache: the guest's root is read-only. No hypothesis plugin: no HIL test uses it, and
    # its import cost each of the guest's three pytest processes ~3 s (the collection 23 s ->
    # 16.5 s, measured in the guest). Not the artefacts' checks: they run on the host after
    return [
        "-m", "hil", TEST_DIR, "--ignore", LOG_TEST_DIR,
        "-p", "no:cacheprovider", "-p", "no:hypothesispytest",
    ]  # fmt: skip


def log_checks_argv(out: Path, extra: Sequence[str]) -> list[str]:
    """pytest on the checks of the runs' artefacts in ``out`` (``tests/hil/logs``), here."""
    return [
        sys.executable, "-m", "pytest", "-m", "hil", LOG_TEST_DIR, "-p", "no:cacheprovider",
        "-v", "--junitxml", str(out / "report-logs.xml"), *extra,
    ]  # fmt: skip


def host_channels(probes: Probes, wanted: int) -> list[str]:
    """The host's channels for the tier: ``vcan0`` and the next ones up to ``wanted`` that are
    up or can be made (none if ``vcan0`` is neither)."""
    channels: list[str] = []
    for i in range(wanted):
        channel = f"vcan{i}"
        if not (probes.host_has_vcan(channel) or probes.try_create_vcan(channel)):
            break
        channels.append(channel)
    return channels


def execute(args: argparse.Namespace, probes: Probes, environ: Mapping[str, str]) -> int:
    """The decision logic of ``rda hil``, with the machine behind ``probes``."""
    if not (args.timeout > 0 and math.isfinite(args.timeout)):  # nan and inf passed
        raise UsageError(f"expected --timeout > 0 seconds and finite, but got {args.timeout}")
    if args.workers < 1:
        raise UsageError(f"expected --workers >= 1, but got {args.workers}")
    try:
        extra = shlex.split(args.pytest_args)
    except ValueError as exc:
        raise UsageError(f"--pytest-args is not valid shell quoting: {exc}") from None
    ci = is_ci(environ)
    out = args.out.expanduser().resolve()
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: expected a folder, but it is a file")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file in the way, /proc, no permission: was a traceback
        raise UsageError(f"--out {out}: cannot make the folder: {exc.strerror or exc}") from None
    log_path = out / "pytest.log"
    # the runs' records of an earlier tier run must never be checked as this one's
    shutil.rmtree(out / "runs", ignore_errors=True)
    root = repo_root()
    env = {"RDA_HIL_OUT": str(out), "RDA_HIL_REQUIRE_VCAN": "1"}
    if ci:
        env["CI"] = environ.get("CI", "true")
    if "RDA_COMPILED" in environ:  # the compiled node modules, or not (rda_base/compiled.py)
        env["RDA_COMPILED"] = environ["RDA_COMPILED"]
    started = time.monotonic()

    try:
        channels = host_channels(probes, args.workers)
        if channels:
            print(f"hil: {', '.join(channels)} up on this host: running pytest here", flush=True)
            argv = pytest_argv(out, extra, len(channels))
            env["RDA_HIL_CHANNELS"] = ",".join(channels)
            where = "host"
            rc = probes.run_on_host(
                argv, cwd=root, env={**environ, **env}, timeout_s=args.timeout,
                log_path=log_path,
            )  # fmt: skip
        elif args.no_vm:
            return _cannot_run(f"this host has no {CHANNEL}, and --no-vm was given", fatal=True)
        else:
            cache = args.cache or hil_vm.default_cache_dir(environ)
            try:
                assets = probes.prepare(cache)
                warmed_s, problem = probes.warm_bytecode(root, collect_args())
                references_s, references_problem = probes.precompute_references(root, out)
                prepared = time.monotonic()
                print(
                    f"hil: prepared in {prepared - started:.1f} s (of which {warmed_s:.1f} s "
                    f"writing the guest's bytecode{f': {problem}' if problem else ''}, "
                    f"{references_s:.1f} s computing the offline references"
                    f"{f': {references_problem}' if references_problem else ''}); "
                    f"booting kernel {assets.kernel_version} under QEMU (software emulation)",
                    flush=True,
                )
                guest_path = os.pathsep.join([str(Path(sys.executable).parent), _GUEST_PATH])
                guest_env = {"PATH": guest_path, "MPLBACKEND": "Agg", "PYTHONUNBUFFERED": "1"}
                channels = [f"vcan{i}" for i in range(args.workers)]
                env["RDA_HIL_CHANNELS"] = ",".join(channels)
                argv = pytest_argv(out, extra, len(channels))
                rc = probes.run_in_vm(
                    assets, shlex.join(argv), [out], args.timeout - (prepared - started),
                    cwd=root, env={**guest_env, **env}, log_path=log_path, channels=channels,
                )  # fmt: skip
            except hil_vm.VmUnavailableError as exc:
                return _cannot_run(str(exc), fatal=ci)
            booted = time.monotonic() - prepared
            where = f"VM (prepare {prepared - started:.1f} s, boot+tests {booted:.1f} s)"
    except hil_vm.HilTimeoutError as exc:
        print(f"HIL tier failed: {exc}", file=sys.stderr)
        return 1

    if rc == NO_TESTS_COLLECTED:
        print(f"HIL tier failed: pytest ran no test (exit 5) from {TEST_DIR}",
              file=sys.stderr)  # fmt: skip
    else:  # also after a failure: what the runs that did finish left is still checked
        left_s = args.timeout - (time.monotonic() - started)
        logs_rc = _check_logs(probes, out, extra, root, environ, left_s)
        rc = rc or logs_rc
    wall = time.monotonic() - started
    print(f"hil: pytest exit {rc} on the {where}; wall time {wall:.1f} s", flush=True)
    for path in plot_logs(out):
        print(f"hil: plotted {path} (on this host)", flush=True)
    print(f"hil: artefacts in {out} (report.xml, report-logs.xml, pytest.log, candump/, "
          "runs/, plots/)", flush=True)  # fmt: skip
    return rc


def _check_logs(
    probes: Probes,
    out: Path,
    extra: Sequence[str],
    root: Path,
    environ: Mapping[str, str],
    timeout_s: float,
) -> int:
    """The checks of the runs' artefacts (``tests/hil/logs``), on this host, after the runs:
    decoding each log again costs seconds of the guest's emulated CPUs and 0.1 s here. Their
    exit status; 0 when ``extra`` (a ``-k``) selected none of them."""
    if timeout_s <= 0:
        print("HIL tier failed: no time left for the checks of the logs", file=sys.stderr)
        return 1
    started = time.monotonic()
    env = {**environ, "RDA_HIL_ARTEFACTS": str(out)}
    try:
        rc = probes.run_log_checks(
            log_checks_argv(out, extra), cwd=root, env=env, timeout_s=timeout_s,
            log_path=out / "pytest-logs.log",
        )  # fmt: skip
    except hil_vm.HilTimeoutError as exc:
        print(f"HIL tier failed: the checks of the logs: {exc}", file=sys.stderr)
        return 1
    print(f"hil: the logs' checks on this host ({LOG_TEST_DIR}): pytest exit {rc} in "
          f"{time.monotonic() - started:.1f} s", flush=True)  # fmt: skip
    return 0 if rc == NO_TESTS_COLLECTED else rc


#: the tier's candump logs that get a Fig. 10-style plot (the clean run and the restart)
PLOTTED_LOGS = ("fig10", "fig9-restart")


def plot_logs(out: Path, names: Sequence[str] = PLOTTED_LOGS) -> list[Path]:
    """Fig. 10-style plots of the tier's candump logs, drawn here rather than in the guest
    (matplotlib takes half a minute to import under emulation): ``rda report LOG --plot``'s
    code, into ``out/plots``. A log the run did not write is skipped; returns the PNGs."""
    from rda.logs import log_summary
    from rda.plots import plot_traces
    from vehicle_model.highway import HIGHWAY

    written = []
    for name in names:
        log = out / "candump" / f"{name}.log"
        if not log.is_file():
            continue
        trace, _ = log_summary(log)
        path = out / "plots" / f"{name}.png"
        path.parent.mkdir(parents=True, exist_ok=True)
        plot_traces({"vcan0": trace}, path, HIGHWAY.safe_limit_m, HIGHWAY.road_border_m,
                    title=f"{name}: decoded from {log.name}")  # fmt: skip
        written.append(path)
    return written


def _cannot_run(reason: str, *, fatal: bool) -> int:
    if fatal:
        print(f"HIL tier could not run: {reason}", file=sys.stderr)
        return 1
    print(f"HIL tier skipped: {reason}")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tools.hil``."""
    from busnode.cli import ArgumentParser, dispatch

    parser = ArgumentParser(prog="python -m tools.hil")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    add_subparser(sub)
    return dispatch(parser, ["hil", *(sys.argv[1:] if argv is None else argv)], parser.prog)
