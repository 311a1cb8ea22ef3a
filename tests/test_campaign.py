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


def test_the_seed_drives_every_sampled_setting() -> None:
    """Two seeds are two campaigns: the plants (but the corners' box), the camera (its
    latency, noise and noise seed) and the driver all change with the seed."""
    a, b = sample_cases(64, seed=4), sample_cases(64, seed=5)
    for name in TABLE1_RANGES:
        rows = slice(0, 64) if name == "u" else slice(16, 64)  # the corners are every seed's
        assert [getattr(c.params, name) for c in a[rows]] != [
            getattr(c.params, name) for c in b[rows]
        ], name
    for name in ("camera_latency_s", "camera_noise_m", "camera_seed"):
        assert [getattr(c.sensors, name) for c in a] != [getattr(c.sensors, name) for c in b]
    for name in ("driver_gain", "driver_time_scale"):
        assert [getattr(c, name) for c in a] != [getattr(c, name) for c in b], name


def test_each_chunk_is_reduced_once_and_the_progress_counts_vehicles() -> None:
    """Three chunks a pair (8, 8 and 4 vehicles): the progress after each chunk counts its
    vehicles, ending at every vehicle of every pair, and the vehicle-seconds are those run."""
    from vehicle_sim.scenarios import get_scenario

    calls: list[tuple[int, int]] = []
    res = run_campaign(
        20, ["fig2"], ["none", "proposed"], workers=1, chunk=8,
        progress=lambda done, total: calls.append((done, total)),
    )  # fmt: skip
    done = [d for d, _ in calls]
    assert {t for _, t in calls} == {40} and done[-1] == 40
    assert sorted(np.diff([0, *done]).tolist()) == [4, 4, 8, 8, 8, 8]
    assert res.vehicle_seconds == pytest.approx(40 * get_scenario("fig2").duration_s)
    assert summarize_campaign(res)["vehicle_seconds"] == pytest.approx(res.vehicle_seconds)


def test_a_dask_connection_closed_while_a_chunk_is_awaited_is_a_lost_worker(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Dask's CommClosedError (an OSError) from a chunk's result: the cluster went away. The
    campaign keeps the chunk already reduced and names the loss (WorkerLostError's line),
    it does not end in Dask's traceback."""
    import logging

    distributed = pytest.importorskip("distributed")
    from distributed.comm.core import CommClosedError

    class Future:
        def __init__(self, task: campaign_module.Task) -> None:
            self.task = task

        def result(self) -> campaign_module.ChunkResult:
            if self.task.start > 0:
                raise CommClosedError("in <TCP (closed)>: Stream is closed")
            return campaign_module.run_chunk(self.task)

    class Client:
        def map(self, fn: Any, tasks: list[campaign_module.Task], pure: bool) -> list[Future]:
            return [Future(t) for t in tasks]

        def cancel(self, futures: list[Future]) -> None:
            pass

        def close(self) -> None:
            pass

    monkeypatch.setattr(campaign_module, "connect", lambda address: Client())
    monkeypatch.setattr(distributed, "as_completed", iter)
    logger = logging.getLogger("distributed.client")
    level = logger.level
    try:
        res = run_campaign(32, ["fig2"], ["none"], scheduler="tcp://127.0.0.1:8786", chunk=16)
    finally:
        logger.setLevel(level)
    assert res.lost is not None
    assert res.lost.startswith("lost the Dask scheduler at tcp://127.0.0.1:8786 while it ran")
    done = res.done[("fig2", "none")]
    assert done[:16].all() and not done[16:].any()


@pytest.fixture(scope="module")
def two_pairs() -> campaign_module.CampaignResult:
    """fig2 and fig10 with the gateway: on fig2 some vehicles leave the road, on fig10 none."""
    return run_campaign(20, ["fig2", "fig10"], ["proposed"], workers=1)


def _stopped_after(
    res: campaign_module.CampaignResult, key: tuple[str, str], rows: slice
) -> campaign_module.CampaignResult:
    """``res`` as if those vehicles of ``key`` had not run (Ctrl-C): not done, NaN metrics."""
    import copy

    out = copy.deepcopy(res)
    out.done[key][rows] = False
    for values in out.metrics[key].values():
        values[rows] = np.nan
    return out


def test_the_worst_case_is_the_largest_excursion_among_the_vehicles_run(
    two_pairs: campaign_module.CampaignResult,
) -> None:
    """Per pair, the vehicle of the largest max |y_cg| among those run, and its replay; over
    the campaign, the pair's worst of the largest. Also after Ctrl-C left some not run."""
    from rda.campaign_report import replay_command

    for res in (two_pairs, _stopped_after(two_pairs, ("fig2", "proposed"), slice(0, 10))):
        rep = summarize_campaign(res)
        for run in rep["runs"]:
            key = (run["scenario"], run["method"])
            y = np.where(res.done[key], res.metrics[key]["max_abs_y_cg_m"], -np.inf)
            i = int(np.argmax(y))
            worst = run["worst"]
            assert worst["vehicle"] == i and res.done[key][i]
            assert worst["max_abs_y_cg_m"] == y[i]
            assert worst["replay"] == replay_command(*key, res.cases[i])
        top = max(rep["runs"], key=lambda r: r["worst"]["max_abs_y_cg_m"])
        assert rep["worst"]["scenario"] == top["scenario"] == "fig2"
        assert rep["worst"]["max_abs_y_cg_m"] == top["worst"]["max_abs_y_cg_m"]


def test_departures_are_counted_with_their_bound(
    two_pairs: campaign_module.CampaignResult,
) -> None:
    """The departures are the vehicles the batch saw leave the road (some of fig2's, none of
    fig10's), their rate and its exact bound."""
    rep = summarize_campaign(two_pairs)
    by_pair = {(r["scenario"], r["method"]): r for r in rep["runs"]}
    departed = {key: int(m["departed"].sum()) for key, m in two_pairs.metrics.items()}
    assert 0 < departed[("fig2", "proposed")] < 20 and departed[("fig10", "proposed")] == 0
    for key, k in departed.items():
        run = by_pair[key]
        assert (run["vehicles"], run["departures"]) == (20, k)
        assert run["departure_rate"] == k / 20
        assert run["departure_rate_upper_95"] == clopper_pearson_upper(k, 20)
    assert by_pair[("fig2", "proposed")]["worst"]["departed"] is True
    assert by_pair[("fig10", "proposed")]["worst"]["departed"] is False


def test_a_pair_stopped_early_is_neither_complete_nor_safe(
    two_pairs: campaign_module.CampaignResult,
) -> None:
    """Half of one pair run: not complete. None of a pair run: no rate, nothing worst, and
    the bound on its departure rate is 1 (nothing is known), not 0."""
    from rda.campaign_report import format_report

    assert summarize_campaign(two_pairs)["complete"] is True
    half = _stopped_after(two_pairs, ("fig10", "proposed"), slice(10, 20))
    rep = summarize_campaign(half)
    assert rep["complete"] is False and rep["runs"][1]["vehicles"] == 10
    none = _stopped_after(half, ("fig2", "proposed"), slice(0, 20))
    rep = summarize_campaign(none)
    run = rep["runs"][0]
    assert (run["vehicles"], run["departures"], run["departure_rate"]) == (0, 0, None)
    assert run["departure_rate_upper_95"] == 1.0 and "worst" not in run
    assert rep["worst"]["scenario"] == "fig10" and rep["complete"] is False
    assert "fig2         proposed       0  (none run)" in format_report(rep)


def test_the_distributions_are_the_percentiles_of_the_vehicles_run(
    two_pairs: campaign_module.CampaignResult,
) -> None:
    from rda_base.units import DEG_PER_RAD

    res = _stopped_after(two_pairs, ("fig2", "proposed"), slice(0, 5))
    for run in summarize_campaign(res)["runs"]:
        key = (run["scenario"], run["method"])
        peak = res.metrics[key]["max_abs_correction_rad"][res.done[key]] * DEG_PER_RAD
        y = res.metrics[key]["max_abs_y_cg_m"][res.done[key]]
        for q in (50.0, 95.0, 99.0, 100.0):
            assert run["peak_command_deg"][f"p{q:g}"] == pytest.approx(np.percentile(peak, q))
            assert run["max_abs_y_cg_m"][f"p{q:g}"] == pytest.approx(np.percentile(y, q))
        assert run["max_abs_y_cg_m"]["p100"] == run["worst"]["max_abs_y_cg_m"] == y.max()


def test_every_vehicles_replay_command_gives_back_its_case() -> None:
    """The replay command, read as ``rda simulate`` reads it, is the vehicle's case: plant,
    sensor chain and driver variation (also a driver gain or time scale below 1)."""
    from rda.campaign_report import replay_command
    from rda.cli import build_parser
    from rda.commands.simulate import parse_params
    from vehicle_sim.batch import VehicleCase
    from vehicle_sim.sensors import parse_sensor

    parser = build_parser("simulate")
    cases = sample_cases(64, seed=4)
    assert min(c.driver_gain for c in cases) < 1.0 < max(c.driver_gain for c in cases)
    assert min(c.driver_time_scale for c in cases) < 1.0 < max(c.driver_time_scale for c in cases)
    for case in cases:
        args = parser.parse_args(shlex.split(replay_command("fig9", "direct", case))[1:])
        assert (args.command, args.scenario, args.method) == ("simulate", "fig9", "direct")
        got = VehicleCase(
            parse_params(args.param), parse_sensor(args.sensor), args.driver_gain,
            args.driver_time_scale,
        )  # fmt: skip
        assert got == case
