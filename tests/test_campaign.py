"""``rda campaign`` (rda/campaign.py): sampling, the exact bound, the worst case's replay,
Dask against local, Ctrl-C, and bad input."""

from __future__ import annotations

import concurrent.futures
import contextlib
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rda.campaign as campaign_module
from busnode.cli import stop_on_signals
from rda.campaign import CAMPAIGN_RANGES, make_tasks, run_campaign, sample_cases
from rda.campaign_report import clopper_pearson_upper, summarize_campaign
from rda_base.errors import UsageError
from tests.cli_util import assert_usage_error, rda
from vehicle_model.params import TABLE1_RANGES, table1_corners


def test_sampling_covers_the_corners_and_the_ranges() -> None:
    cases = sample_cases(64, seed=4)
    box = {(c.params.m, c.params.Iz, c.params.Cf, c.params.Cr) for c in cases[:16]}
    corners = {(p.m, p.Iz, p.Cf, p.Cr) for p in table1_corners((25.0,))}
    assert box == corners
    for name, (lo, hi) in TABLE1_RANGES.items():
        v = np.array([getattr(c.params, name) for c in cases])
        assert lo <= v.min() and v.max() <= hi
        if name == "u":
            assert v.max() - v.min() > 0.8 * (hi - lo)  # a Latin hypercube spreads
    lat = np.array([c.sensors.camera_latency_s for c in cases])
    np.testing.assert_allclose(lat * 100, np.round(lat * 100), atol=1e-9)  # whole periods
    assert lat.min() == 0.0 and lat.max() == CAMPAIGN_RANGES["camera_latency_s"][1]
    for name in ("driver_gain", "driver_time_scale"):
        lo, hi = CAMPAIGN_RANGES[name]
        assert all(lo <= getattr(c, name) <= hi for c in cases)
    assert len({c.sensors.camera_seed for c in cases}) == 64
    assert sample_cases(64, seed=4) == cases  # reproducible
    assert sample_cases(64, seed=5) != cases


def test_a_camera_setting_given_with_sensor_is_fixed_for_every_vehicle() -> None:
    """``--sensor camera_latency_s=0.1`` once did nothing (the latency was sampled anyway).
    Fixed, it is every vehicle's; the plants, the driver and the noise stay as sampled."""
    from vehicle_sim.sensors import parse_sensor

    base = parse_sensor(["camera_latency_s=0.1"])
    free = sample_cases(64, seed=4, base=base)
    fixed = sample_cases(64, seed=4, base=base, fixed=["camera_latency_s"])
    assert len({c.sensors.camera_latency_s for c in free}) > 1
    assert {c.sensors.camera_latency_s for c in fixed} == {0.1}
    for a, b in zip(free, fixed, strict=True):
        assert a.params == b.params and a.driver_gain == b.driver_gain
        assert a.sensors.camera_noise_m == b.sensors.camera_noise_m
    with pytest.raises(UsageError, match="fixed camera settings"):
        run_campaign(4, ["fig10"], ["proposed"], fixed=["actuator_latency_s"])


def test_the_campaign_says_which_camera_settings_it_fixed(tmp_path: Path) -> None:
    js = tmp_path / "s.json"
    out = rda(
        "campaign", "--n", "4", "--no-progress", "--sensor", "camera_noise_m=0.01",
        "--summary-json", str(js),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "fixed for every vehicle (--sensor), not sampled: camera_noise_m=0.01" in out.stdout
    rep = json.loads(js.read_text())
    assert rep["fixed_sensors"] == ["camera_noise_m"]
    assert "--sensor camera_noise_m=0.01 " in rep["worst"]["replay"]


def test_clopper_pearson_against_reference_values() -> None:
    """k = 0 has the closed form 1 - alpha^(1/n); k > 0 checked against the binomial tail."""
    from scipy.optimize import brentq
    from scipy.stats import binom

    for n in (1, 10, 1000, 10_000):
        np.testing.assert_allclose(clopper_pearson_upper(0, n), 1 - 0.05 ** (1 / n), rtol=1e-12)
    for k, n in ((1, 10), (3, 100), (50, 1000)):
        ref = brentq(lambda p, k=k, n=n: binom.cdf(k, n, p) - 0.05, 1e-12, 1 - 1e-12, xtol=1e-15)
        np.testing.assert_allclose(clopper_pearson_upper(k, n), ref, rtol=1e-9)
    assert clopper_pearson_upper(7, 7) == 1.0


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_dask_local_cluster_equals_the_local_run() -> None:
    distributed = pytest.importorskip("distributed")
    kw = {"n": 40, "scenarios": ["fig10", "fig2"], "methods": ["proposed", "none"], "seed": 11}
    local = run_campaign(workers=1, **kw)  # type: ignore[arg-type]
    cluster_kw = {"n_workers": 1, "threads_per_worker": 1, "processes": False}
    loopback = {"protocol": "tcp", "host": "127.0.0.1", "dashboard_address": None}
    with distributed.LocalCluster(**cluster_kw, **loopback) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        remote = run_campaign(scheduler=cluster.scheduler_address, **kw)  # type: ignore[arg-type]
    assert remote.done.keys() == local.done.keys()
    for key in local.metrics:
        assert remote.done[key].all()
        _same(remote.metrics[key], local.metrics[key])
    a, b = summarize_campaign(local), summarize_campaign(remote)
    assert a["runs"] == b["runs"]


def test_the_cli_on_dask_equals_the_cli_locally(tmp_path: Path) -> None:
    """``rda campaign --scheduler`` (a subprocess) against a LocalCluster on 127.0.0.1."""
    distributed = pytest.importorskip("distributed")
    common = ["campaign", "--n", "20", "--scenario", "fig9", "--method", "proposed,none"]
    local = rda(*common, "--summary-json", str(tmp_path / "local.json"))
    assert local.returncode == 0, local.stderr
    cluster_kw = {"n_workers": 1, "threads_per_worker": 1, "processes": False}
    loopback = {"protocol": "tcp", "host": "127.0.0.1", "dashboard_address": None}
    with distributed.LocalCluster(**cluster_kw, **loopback) as cluster:
        remote = rda(
            *common, "--scheduler", cluster.scheduler_address,
            "--summary-json", str(tmp_path / "dask.json"),
        )  # fmt: skip
    assert remote.returncode == 0, remote.stderr
    a = json.loads((tmp_path / "local.json").read_text())
    b = json.loads((tmp_path / "dask.json").read_text())
    assert a["runs"] == b["runs"] and b["workers"].startswith("dask tcp://127.0.0.1:")


def test_worst_case_replays_with_rda_simulate(tmp_path: Path) -> None:
    out = tmp_path / "c.json"
    proc = rda(
        "campaign", "--n", "24", "--scenario", "fig10", "--method", "proposed",
        "--seed", "3", "--summary-json", str(out), "--workers", "1",
        "--plot", str(tmp_path / "plots"),
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    pngs = sorted(p.name for p in (tmp_path / "plots").glob("*.png"))
    assert pngs == ["campaign-fig10-histograms.png", "campaign-fig10-proposed-scatter.png"]
    assert all((tmp_path / "plots" / p).read_bytes()[:4] == b"\x89PNG" for p in pngs)
    rep = json.loads(out.read_text())
    worst = rep["runs"][0]["worst"]
    assert worst["replay"] in proc.stdout
    args = shlex.split(worst["replay"])
    assert args[:2] == ["rda", "simulate"]
    single = tmp_path / "s.json"
    sim = rda(*args[1:], "--summary-json", str(single))
    assert sim.returncode == 0, sim.stderr
    s = json.loads(single.read_text())
    assert s["departed"] == worst["departed"]
    for name in (
        "max_abs_y_cg_m", "max_abs_correction_rad", "correction_before_first_unsafe_rad",
        "residual_correction_rad",
    ):  # fmt: skip
        assert s[name] == pytest.approx(worst[name], rel=1e-9, abs=1e-12), name


@pytest.mark.parametrize(("stop", "status"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_or_sigterm_reports_what_was_done_and_ends_the_workers(
    tmp_path: Path, stop: signal.Signals, status: int
) -> None:
    """Ctrl-C, or SIGTERM from a test bench's supervisor: the campaign reports what was
    done, with status 128 + the signal. After SIGTERM its pool's workers used to be left
    running for good."""
    out = tmp_path / "partial.json"
    with _campaign_running(tmp_path, "--summary-json", str(out)) as proc:
        workers = _children(proc.pid)
        assert len(workers) >= 2, workers
        proc.send_signal(stop)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == status, stderr
    assert "INTERRUPTED, partial" in stdout and "Traceback" not in stderr
    rep = json.loads(out.read_text())
    assert rep["interrupted"] and not rep["complete"]
    done = rep["runs"][0]["vehicles"]
    assert 0 < done < 20000 and done % 100 == 0
    assert rep["runs"][0]["departure_rate_upper_95"] <= 1.0
    assert rep["worst"]["replay"].startswith("rda simulate --scenario fig10")
    assert _gone(workers), f"workers {workers} outlived the campaign"


def test_ctrl_c_inside_the_pools_wait_is_not_raised_there(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Ctrl-C pressed while the local runner is inside ``concurrent.futures.wait``: raised
    there, it can leave some of the futures' locks taken, and the pool's shutdown then hangs
    (it did once in the suite). The runner takes it as an event and raises KeyboardInterrupt
    itself once the pool is shut down, having yielded only chunks that finished."""
    real_wait = concurrent.futures.wait
    calls: list[int] = []
    raised_in_wait: list[int] = []

    def wait_with_ctrl_c(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        try:
            if len(calls) == 2:
                os.kill(os.getpid(), signal.SIGINT)
            return real_wait(*args, **kwargs)
        except KeyboardInterrupt:
            raised_in_wait.append(1)
            raise

    monkeypatch.setattr(campaign_module, "wait", wait_with_ctrl_c)
    tasks = make_tasks(sample_cases(6, 0), ["fig2"], ["proposed"], 1)
    before = signal.getsignal(signal.SIGINT)
    got = []
    with pytest.raises(KeyboardInterrupt):
        for chunk in campaign_module._local_results(tasks, 2):
            got.append(chunk.start)
    assert not raised_in_wait
    assert len(got) < len(tasks) and len(set(got)) == len(got)
    assert signal.getsignal(signal.SIGINT) is before


def test_an_error_while_chunks_run_shuts_the_pool_and_puts_ctrl_c_back() -> None:
    def progress(done: int, total: int) -> None:
        raise RuntimeError("the progress display broke")

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(RuntimeError, match="progress display") as error:
        run_campaign(6, ["fig2"], ["proposed"], workers=2, chunk=1, progress=progress)
    # while the error and its traceback live (as a caller's handler keeps them), not when
    # the runner happens to be collected
    assert error.tb is not None and signal.getsignal(signal.SIGINT) is before


def test_ctrl_c_as_an_event_sets_it_and_puts_the_handler_back() -> None:
    """What the local runner uses (:func:`busnode.cli.stop_on_signals`, SIGINT alone)."""
    before = signal.getsignal(signal.SIGINT)
    interrupted = threading.Event()
    with stop_on_signals(interrupted, [signal.SIGINT]):
        assert not interrupted.is_set()
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # left as it was
        os.kill(os.getpid(), signal.SIGINT)
        assert interrupted.wait(5.0)
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(KeyboardInterrupt):  # as before: Python's own handler raises
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--n", "0"], "--n must be >= 1"),
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--method", "proposed,bogus"], "unknown method 'bogus'"),
        (["--sensor", "actuator_latency_s=0.005"], "multiple of"),
        (["--sensor", "camera_noise_m"], "NAME=VALUE"),
        (["--workers", "0"], "--workers must be >= 1"),
        (["--seed", "-1"], "--seed must be >= 0"),  # once numpy's traceback
        (["--chunk", "0"], "--chunk must be >= 1"),
        (["--scheduler", "tcp://127.0.0.1:9"], "cannot reach the Dask scheduler"),
        # Dask's own tracebacks, once; and "" ran locally without a word
        (["--scheduler", "not-an-address"], "--scheduler: expected tcp://HOST:PORT"),
        (["--scheduler", "tcp://127.0.0.1:abc"], "--scheduler: expected tcp://HOST:PORT"),
        (["--scheduler", "tls://127.0.0.1:8786"], "expected a tcp:// address"),
        (["--scheduler", "tcp://127.0.0.1:99999"], "expected a port in 1..65535"),
        (["--scheduler", ""], "--scheduler: expected tcp://HOST:PORT"),
        # each pair was run once per repeat (4x the work for one row)
        (["--scenario", "fig10,fig2,fig10"], "--scenario: expected each name once, got fig10"),
        (["--method", "none,none"], "--method: expected each name once, got none"),
        # before the campaign runs, not after it (once a traceback at the end)
        (["--summary-json", "/proc/no-such-folder/s.json"], "--summary-json"),
        (["--plot", "/proc/no-such-folder"], "--plot /proc/no-such-folder: cannot write in it"),
        (["--plot", "/proc/version"], "expected a folder, but it is a file"),
    ],
)
def test_bad_input_is_one_line_and_status_2(args: list[str], needle: str) -> None:
    base = [] if args[0] == "--n" else ["--n", "4"]
    assert_usage_error(rda("campaign", *base, *args), needle)


def test_latin_hypercube_has_one_point_per_stratum() -> None:
    from rda.campaign import latin_hypercube

    u = latin_hypercube(50, 9, np.random.default_rng(2))
    assert u.shape == (50, 9) and (u >= 0).all() and (u < 1).all()
    for j in range(9):
        assert sorted(np.floor(u[:, j] * 50).astype(int)) == list(range(50))


def _children(pid: int) -> list[int]:
    """The pids of ``pid``'s children (Linux's /proc)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _gone(pids: list[int], within_s: float = 30.0) -> bool:
    """Whether every process of ``pids`` has ended (a zombie counts as ended)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        alive = []
        for pid in pids:
            with contextlib.suppress(OSError):
                if "State:\tZ" not in Path(f"/proc/{pid}/status").read_text():
                    alive.append(pid)
        if not alive:
            return True
        time.sleep(0.1)
    return False


@contextlib.contextmanager
def _campaign_running(tmp_path: Path, *extra: str) -> Iterator[subprocess.Popen[str]]:
    """``rda campaign`` with two local workers, once its first chunk has been reduced; killed
    if it is still running at the end."""
    proc = subprocess.Popen(
        [
            sys.executable, "-m", "rda.cli", "campaign", "--n", "20000", "--chunk", "100",
            "--workers", "2", "--scenario", "fig10", *extra,
        ],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # the first finished chunk prints a progress line
            if line.startswith("campaign: ") and "vehicles" in line:
                break
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_the_workers_end_with_a_campaign_killed_outright(tmp_path: Path) -> None:
    """SIGKILL gives the campaign no chance to stop its pool: the kernel ends the workers
    (``PR_SET_PDEATHSIG``, rda.workers.die_with_parent)."""
    with _campaign_running(tmp_path) as proc:
        workers = _children(proc.pid)
        assert len(workers) >= 2, workers
        proc.kill()
        proc.communicate(timeout=60)
    assert _gone(workers), f"workers {workers} outlived the campaign"


def test_a_lost_dask_cluster_keeps_what_was_done(tmp_path: Path) -> None:
    """The cluster goes away mid-campaign: the chunks already reduced are reported and
    written, then one line says what happened, status 2. It was Dask's traceback, status 1,
    and nothing written."""
    distributed = pytest.importorskip("distributed")
    out = tmp_path / "lost.json"
    cluster_kw = {"n_workers": 1, "threads_per_worker": 1, "processes": False}
    loopback = {"protocol": "tcp", "host": "127.0.0.1", "dashboard_address": None}
    with distributed.LocalCluster(**cluster_kw, **loopback) as cluster, _campaign_running(
        tmp_path, "--scheduler", cluster.scheduler_address, "--summary-json", str(out)
    ) as proc:
        cluster.close()
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2, stderr
    assert "STOPPED by a lost worker, partial" in stdout
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("rda campaign: error: lost the Dask scheduler at tcp://127.0.0.1:")
    assert "Traceback" not in stderr
    rep = json.loads(out.read_text())
    assert rep["lost"] and 0 < rep["runs"][0]["vehicles"] < 20000


def test_the_report_says_what_it_did_not_cover_exactly() -> None:
    """Fewer than 16 vehicles run only some corners; a fixed camera seed is printed whole
    (it was %g: 2.24265e+09); an actuator below the gateway's authority saturates, and the
    report says so (it said nothing: the authority column is the gateway's)."""
    from rda.campaign_report import format_report
    from vehicle_sim.sensors import parse_sensor

    chain = parse_sensor(["camera_seed=2242647588", "actuator_max_angle_rad=0.02"])
    res = run_campaign(4, ["fig2"], ["direct"], workers=1, base_chain=chain, fixed=["camera_seed"])
    rep = summarize_campaign(res)
    text = format_report(rep)
    assert "camera_seed=2242647588" in text
    assert rep["corners"] == 4 and "only 4 of the 16 corners" in text
    run = rep["runs"][0]
    assert run["peak_command_over_actuator"] == 4  # fig2's direct law asks for ~1.5 deg
    assert "4 of 4 vehicles were sent more than the actuator's +-1.146 deg" in text
    full = summarize_campaign(run_campaign(4, ["fig2"], ["direct"], workers=1))
    assert full["runs"][0]["peak_command_over_actuator"] == 0  # the default 5 deg


def test_the_plots_of_an_interrupted_campaign_count_what_ran(tmp_path: Path) -> None:
    """After Ctrl-C the plots' titles said the vehicles asked for, and empty plots were
    written for pairs that never ran."""
    from matplotlib import pyplot as plt

    from rda.campaign_plots import plot_campaign

    res = run_campaign(20, ["fig2", "fig10"], ["proposed", "none"], workers=1)
    res.done[("fig2", "none")][10:] = False  # as if stopped: half of one pair
    res.done[("fig10", "proposed")][:] = False  # and none of fig10
    res.done[("fig10", "none")][:] = False
    titles: list[str] = []
    real_savefig = plt.Figure.savefig

    def savefig(fig: Any, *args: Any, **kwargs: Any) -> None:
        titles.append(fig.get_suptitle())
        real_savefig(fig, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt.Figure, "savefig", savefig)
        written = sorted(p.name for p in plot_campaign(res, tmp_path))
    assert written == [
        "campaign-fig2-histograms.png", "campaign-fig2-none-scatter.png",
        "campaign-fig2-proposed-scatter.png",
    ]  # fmt: skip
    assert titles[0] == "fig2: vehicles run: proposed 20, none 10 of 20 asked, seed 0"
    assert "(10 vehicles)" in titles[2]


def test_no_more_worker_processes_than_tasks() -> None:
    """``--workers 100000`` forked 2100 processes for two tasks, and hung."""
    res = run_campaign(20, ["fig2"], ["none"], workers=100_000)
    assert res.workers == "2 local processes" and all(d.all() for d in res.done.values())


def test_a_killed_worker_process_keeps_what_was_done(tmp_path: Path) -> None:
    """A local worker killed (the OOM killer, a user's kill -9): the pool breaks; the chunks
    already reduced are reported and written, then one line, status 2."""
    out = tmp_path / "lost.json"
    with _campaign_running(tmp_path, "--summary-json", str(out)) as proc:
        workers = _children(proc.pid)
        assert workers, "no worker process"
        os.kill(workers[0], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 2, stderr
    assert "STOPPED by a lost worker, partial" in stdout and "Traceback" not in stderr
    assert stderr.strip().splitlines()[-1].startswith(
        "rda campaign: error: a local worker process ended while it ran"
    )
    rep = json.loads(out.read_text())
    assert rep["lost"] and 0 < rep["runs"][0]["vehicles"] < 20000
    assert _gone(workers), f"workers {workers} outlived the campaign"
