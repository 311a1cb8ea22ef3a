"""Open-loop replay of wall-clock logs (``rda replay`` on a log without SimSync frames).

What "agrees with the run that recorded it" means here, precisely (see :mod:`rda.open_loop`):
each logged correction is paired with the replayed cycle of its grid period. The pair has the
*same inputs* when the latest frame of each input stamped before the logged correction is the
latest one the replayed cycle latched, and none was stamped within a guard (1 ms) before the
correction (it might have reached the live gateway after it read its bus). While every pair so
far had the same inputs and the live gateway skipped no cycle (``same_history``), the
corrections must be bit-identical: that is the deterministic claim, asserted exactly. How long
that lasts depends on the live run's jitter, so beyond it only counts are compared, with
tolerances, never timings.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from dbc.codec import (
    Codec,
    Faults,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SimSync,
)
from gateway.inputs import INPUT_TYPES
from rda import replay_jobs
from rda.logs import read_log
from rda.open_loop import ReplayOptions, compare, open_loop
from rda.replay_jobs import LogJob, replay_job, replay_many
from tests.cli_util import assert_usage_error, rda

PERIOD_S = 0.01
CORR_ID = Codec.default().frame_id(GatewayCorrection)


def _write_log(frames: list[can.Message], path: Path) -> Path:
    writer = can.Logger(str(path), channel="test")
    try:
        for m in frames:
            writer.on_message_received(m)
    finally:
        writer.stop()
    return path


@pytest.fixture(scope="module")
def wall_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real-time run of both nodes in one process (python-can's virtual bus)."""
    log = tmp_path_factory.mktemp("wall") / "fig2-wall.log"
    out = rda(
        "run", "--clock", "wall", "--transport", "virtual", "--scenario", "fig2",
        "--duration", "4", "--log", str(log), "--quiet",
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return log


@pytest.fixture(scope="module")
def sync_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    log = tmp_path_factory.mktemp("sync") / "fig2-sync.log"
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig2", "--log", str(log), "--quiet"
    )
    assert out.returncode == 0, out.stderr
    return log


def retimed_as_wall_clock(
    frames: list[can.Message], codec: Codec, lead_s: float = 1e-3
) -> list[can.Message]:
    """A lock-step log as a perfectly regular wall-clock one: cycle k's inputs ``lead_s``
    before ``k * period``, its correction (and status) 0.2 ms after; SimSync and the hellos
    dropped."""
    sync_id = codec.frame_id(SimSync)
    out_ids = {codec.frame_id(GatewayCorrection), codec.frame_id(GatewayStatus)}
    k = -1
    offset_us = 0
    retimed = []
    for m in frames:
        fid = m.arbitration_id
        if fid == sync_id:
            k += 1
            offset_us = 0
            continue
        offset_us += 1
        if fid in out_ids:
            if k < 0:
                continue  # a hello before the first sync
            t = k * PERIOD_S + 2e-4 + offset_us * 1e-6
        else:
            t = (k + 1) * PERIOD_S - lead_s + offset_us * 1e-6
        retimed.append(
            can.Message(timestamp=100.0 + t, arbitration_id=fid, data=m.data, is_extended_id=False)
        )
    return retimed


def test_a_regular_wall_clock_log_replays_identically(sync_log: Path) -> None:
    """The same inputs at every cycle: every correction identical, open loop."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    result = open_loop(frames, codec)
    cmp = compare(frames, result, codec)
    assert cmp.paired == 600  # fig2: 6 s
    assert cmp.same_inputs == cmp.same_history == cmp.identical == cmp.paired
    assert cmp.uncertain == 0
    assert cmp.mismatched_in_history == 0 and cmp.max_abs_diff_rad == 0.0
    assert cmp.logged_active == cmp.replayed_active > 400


@pytest.mark.parametrize("lead_s", [1e-3, 5e-3, 8e-3])
def test_the_cars_phase_does_not_change_the_replay(
    tmp_path_factory: pytest.TempPathFactory, lead_s: float
) -> None:
    """fig10 (whose corrections stay inside the limits, unlike fig2's), the car's frames
    ``lead_s`` before the gateway's cycle: every correction identical. The live gateway stamps
    a frame when it drains it, just before its cycle, so the time a frame waited for the cycle
    is in no age it computes (the camera's, which aligns the DDE, eq. 15); the replay must not
    count it either. With the log's stamps as receive times, 8 ms made 99 of 1500 differ."""
    log = tmp_path_factory.mktemp("fig10") / "fig10-sync.log"
    out = rda("run", "--transport", "virtual", "--scenario", "fig10", "--log", str(log), "--quiet")
    assert out.returncode == 0, out.stderr
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(log), codec, lead_s)
    cmp = compare(frames, open_loop(frames, codec), codec)
    assert cmp.paired == 1500
    assert cmp.same_history == cmp.identical == cmp.paired
    assert cmp.max_abs_diff_rad == 0.0


def test_the_history_ends_where_the_recorded_gateway_was_switched_off(sync_log: Path) -> None:
    """At cycle 400 the recorded gateway is switched off (a GatewayStatus OFF / DISABLED, as
    its stop event gives in real time) and its corrections fade: not the replay's business,
    which no log input explains. The pairs before stay in step; without the status, the same
    fade is a mismatch in the history."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    corr_id = codec.frame_id(GatewayCorrection)
    t_off = 100.0 + 400 * PERIOD_S
    faded = [
        codec.encode(GatewayCorrection(0.0, True), 0) if m.arbitration_id == corr_id
        and m.timestamp > t_off else m
        for m in frames
    ]  # fmt: skip
    for m, old in zip(faded, frames, strict=True):
        m.timestamp = old.timestamp
    off = codec.encode(GatewayStatus(GatewayMode.OFF, Faults.NONE, 0, 0.0, ModeReason.DISABLED), 0)
    off.timestamp = t_off + 3e-4
    cmp = compare(faded, open_loop(faded, codec), codec)
    assert cmp.mismatched_in_history > 0  # the fade, unexplained
    switched = sorted([*faded, off], key=lambda m: m.timestamp)
    cmp = compare(switched, open_loop(switched, codec), codec)
    # the status may be one cycle (GenMsgDelayTime, 20 ms) late: cycle 399 is left out too
    assert cmp.same_history == 399
    assert cmp.mismatched_in_history == 0


def test_a_wrong_method_is_seen(sync_log: Path, tmp_path: Path) -> None:
    """And ``rda replay --compare`` fails on it: the same code on the same inputs must give
    the same corrections (it exited 0 whatever it found)."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    cmp = compare(frames, open_loop(frames, codec, ReplayOptions(method="direct")), codec)
    assert cmp.mismatched_in_history > 0 and cmp.identical < cmp.paired
    log = _write_log(frames, tmp_path / "regular.log")
    assert rda("replay", str(log), "--compare").returncode == 0
    out = rda("replay", str(log), "--compare", "--method", "direct")
    assert out.returncode == 1, out.stdout
    assert f"DIFFERENT: {cmp.mismatched_in_history} corrections differ" in out.stdout


def test_a_late_cycle_breaks_the_history_only_from_there(sync_log: Path) -> None:
    """Cycle 300's inputs arrive 1 ms after its grid point and the live cycle ran 3 ms late
    and saw them; the replay on the grid did not. The pairs before it stay in step."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    input_ids = {codec.frame_id(t) for t in INPUT_TYPES}
    t_cut = 100.0 + 300 * PERIOD_S
    for m in frames:
        if m.arbitration_id in input_ids and t_cut - 2e-3 < m.timestamp < t_cut:
            m.timestamp += 2e-3  # 1 ms after the grid point
        elif m.arbitration_id not in input_ids and t_cut < m.timestamp < t_cut + 1e-3:
            m.timestamp += 3e-3  # the live cycle, late
    frames.sort(key=lambda m: m.timestamp)
    cmp = compare(frames, open_loop(frames, codec), codec)
    assert cmp.same_history == 300
    assert cmp.mismatched_in_history == 0
    assert cmp.same_inputs == cmp.paired - 1  # only cycle 300 latched other frames


def test_an_input_just_before_a_logged_correction_is_uncertain(sync_log: Path) -> None:
    """The live gateway may not have had a frame stamped 0.1 ms before its correction: that
    pair is uncertain, and ends the stretch in step."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    steering = codec.frame_id(INPUT_TYPES[0])
    t_cut = 100.0 + 200 * PERIOD_S
    for m in frames:
        if m.arbitration_id == steering and t_cut - 2e-3 < m.timestamp < t_cut:
            m.timestamp = t_cut + 1e-4  # 0.1 ms before cycle 200's logged correction
    frames.sort(key=lambda m: m.timestamp)
    cmp = compare(frames, open_loop(frames, codec), codec)
    assert cmp.uncertain == 1 and cmp.same_history == 200
    assert compare(frames, open_loop(frames, codec), codec, guard_s=0.0).uncertain == 0


def test_a_late_first_cycle_does_not_shift_the_grid(sync_log: Path) -> None:
    """The recorded gateway's first cycle ran 3 ms late: the grid stays in phase with its
    other cycles (their median phase), and every pair stays in step."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    regular = open_loop(frames, codec).grid_t0_s
    assert regular is not None
    out_ids = {codec.frame_id(GatewayCorrection), codec.frame_id(GatewayStatus)}
    first = min(m.timestamp for m in frames if m.arbitration_id in out_ids)
    for m in frames:
        if m.arbitration_id in out_ids and m.timestamp < first + 1e-3:
            m.timestamp += 3e-3
    frames.sort(key=lambda m: m.timestamp)
    result = open_loop(frames, codec)
    assert result.grid_t0_s == pytest.approx(regular, abs=1e-5)
    cmp = compare(frames, result, codec)
    assert cmp.paired == cmp.same_history == cmp.identical == 600


def test_a_skipped_live_cycle_ends_the_history(sync_log: Path) -> None:
    """The recorded gateway skipped cycle 300 (an overrun: no correction in its period). Its
    law then did not run a cycle the replay ran, so the pairs after it are not in step with
    it any more, whatever they latched: the history ends there, and no later difference is
    called a mismatch within it."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    t_cut = 100.0 + 300 * PERIOD_S
    skipped = [
        m for m in frames
        if not (m.arbitration_id == CORR_ID and t_cut < m.timestamp < t_cut + 1e-3)
    ]  # fmt: skip
    assert len(skipped) == len(frames) - 1
    cmp = compare(skipped, open_loop(skipped, codec), codec)
    assert cmp.paired == cmp.same_inputs == 599
    assert cmp.same_history == 300


def test_a_gzipped_log_replays_as_the_plain_one(sync_log: Path, tmp_path: Path) -> None:
    """``drive.log.gz`` is read as the candump log it holds (by both its suffixes), as the
    plain ``drive.log`` is; it was read as an unknown ``.gz`` format."""
    codec = Codec.default()
    frames = retimed_as_wall_clock(read_log(sync_log), codec)
    plain = _write_log(frames, tmp_path / "drive.log")
    packed = _write_log(frames, tmp_path / "drive.log.gz")
    assert packed.read_bytes()[:2] == b"\x1f\x8b"  # gzip's magic
    a, b = (replay_job(LogJob.from_path(p), ReplayOptions(), True) for p in (plain, packed))
    assert (a.kind, b.kind) == ("wall", "wall"), b.notes
    assert (b.cycles, b.sent, b.comparison) == (a.cycles, a.sent, a.comparison)
    assert a.comparison is not None and a.comparison.same_history == 600


def test_a_wall_clock_run_replays_in_step_with_its_recording(
    wall_log: Path, tmp_path: Path
) -> None:
    out = rda("replay", str(wall_log), "--compare", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "open loop" in out.stdout and "compared" in out.stdout
    codec = Codec.default()
    frames = read_log(wall_log)
    result = open_loop(frames, codec)
    cmp = compare(frames, result, codec)
    assert cmp.paired >= 350  # ~4 s at 100 Hz
    assert cmp.same_history >= 1
    assert cmp.mismatched_in_history == 0  # in step: bit-identical
    # beyond the first jitter: counts agree within tolerance (not timings)
    assert abs(cmp.logged_active - cmp.replayed_active) <= max(10, 0.1 * cmp.logged_active)
    assert cmp.logged_active > 100
    # the outputs: a candump log that `rda report` reads, and its CSV
    replay_log = tmp_path / "fig2-wall.replay.log"
    csv = tmp_path / "fig2-wall.replay.csv"
    assert replay_log.is_file() and csv.is_file()
    report = rda("report", str(replay_log), "--csv", str(tmp_path / "again.csv"))
    assert report.returncode == 0, report.stderr
    assert (tmp_path / "again.csv").read_text() == csv.read_text()
    n_corrections = sum(
        1 for m in read_log(replay_log) if m.arbitration_id == codec.frame_id(GatewayCorrection)
    )
    assert n_corrections == len(result.cycles) + 1  # + the last zero correction


def test_lock_step_and_wall_logs_together(sync_log: Path, wall_log: Path) -> None:
    out = rda("replay", str(sync_log), str(wall_log), "--workers", "2")
    assert out.returncode == 0, out.stdout + out.stderr
    assert "lock step" in out.stdout and "bit-exact" in out.stdout and "open loop" in out.stdout


def test_an_unreadable_log_among_several_is_named_and_the_others_replay(
    sync_log: Path, wall_log: Path, tmp_path: Path
) -> None:
    """One bad log of three: it is named with its reason, the other two still replay, and
    the exit status is 2 (bad input), with one error line at the end and no traceback."""
    junk = tmp_path / "junk.log"
    junk.write_text("not a candump line\n")
    out = rda("replay", str(sync_log), str(junk), str(wall_log), "--workers", "2")
    assert out.returncode == 2, out.stdout + out.stderr
    assert "bit-exact" in out.stdout and "open loop" in out.stdout
    assert f"{junk}: NOT REPLAYED: log file {junk} is not a readable .log CAN log" in out.stdout
    errors = [ln for ln in out.stderr.splitlines() if "error" in ln]
    assert errors == [
        f"rda replay: error: 1 of 3 logs could not be replayed: {junk} (the reason above each)"
    ]
    assert "Traceback" not in out.stderr


_REPLAY_JOB = replay_jobs.replay_job


def _replay_or_die(job: LogJob, options: ReplayOptions, with_compare: bool) -> object:
    """A worker's task that kills its own process on a log named ``die.log`` (a worker
    killed, or out of memory, while it ran); every other log replays as usual."""
    if job.name.endswith("die.log"):
        os._exit(9)
    return _REPLAY_JOB(job, options, with_compare)


def test_a_killed_local_worker_keeps_the_logs_done_and_names_those_lost(
    sync_log: Path, wall_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    """A local worker process that dies mid-replay (``BrokenProcessPool``): the logs done
    keep their results, each other log is ``"lost"`` with the reason, and ``rda replay``
    prints what was done, then one line, exit status 2, no traceback. Before, it was
    ``BrokenProcessPool``'s traceback and nothing of what was done."""
    from rda.cli import main

    die = tmp_path / "die.log"
    die.write_bytes(sync_log.read_bytes())
    monkeypatch.setattr(replay_jobs, "replay_job", _replay_or_die)  # the workers are forked
    jobs = [LogJob.from_path(p) for p in (sync_log, wall_log, die)]
    results = replay_many(jobs, ReplayOptions(), workers=2)
    assert [r.name for r in results] == [str(sync_log), str(wall_log), str(die)]
    assert results[2].kind == "lost"
    assert "a local worker process ended while it ran" in results[2].notes[0]
    done = [r for r in results if r.kind != "lost"]
    assert done, "the task before the killer's, in the same worker, was done"
    serial = {r.name: r for r in replay_many(jobs[:2], ReplayOptions(), workers=1)}
    for r in done:
        assert r == serial[r.name]
    for r in results:
        assert r.kind in ("lost", "sync" if r.name == str(sync_log) else "wall")

    status = main(["replay", str(sync_log), str(wall_log), str(die), "--workers", "2"])
    out, err = capsys.readouterr()
    assert status == 2
    assert f"{die}: NOT REPLAYED: a local worker process ended" in out
    assert "bit-exact" in out or "open loop" in out  # what was done is printed
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert len(lines) == 1 and "logs were not replayed" in lines[0], err
    assert "Traceback" not in err


def test_a_lost_dask_cluster_keeps_the_logs_done() -> None:
    """The futures of a cluster that went away: one done before, one cancelled by the loss
    (Dask's ``CancelledError``), one never done. The first keeps its result, the others are
    ``"lost"`` with Dask's reason in one line; a task's own error is still raised."""
    from concurrent.futures import CancelledError, Future

    from rda.open_loop import OpenLoopResult
    from rda.workers import lost, lost_errors

    def future(result: object = None, error: BaseException | None = None) -> Future[object]:
        fut: Future[object] = Future()
        if error is not None:
            fut.set_exception(error)
        elif result is not None:
            fut.set_result(result)
        return fut

    jobs = [LogJob(name, ".log", b"") for name in ("a.log", "b.log", "c.log")]
    done = OpenLoopResult(name="a.log", kind="wall")
    futures = [future(done), future(error=CancelledError("b's key\nlost")), future()]
    seen: list[str] = []
    results = replay_jobs._collect(
        jobs, futures, lost_errors(), lambda exc: lost("tcp://127.0.0.1:1", exc),
        lambda r: seen.append(r.name),
    )  # fmt: skip
    assert results[0] is done and seen == ["a.log"]
    assert [r.kind for r in results[1:]] == ["lost", "lost"]
    why = "lost the Dask scheduler at tcp://127.0.0.1:1 while it ran: b's key lost"
    assert results[1].notes == results[2].notes == [why]
    with pytest.raises(ZeroDivisionError):  # the code's own error is not a lost worker
        replay_jobs._collect(jobs[:1], [future(error=ZeroDivisionError())], lost_errors(),
                             lambda exc: exc, None)  # fmt: skip


def test_corrections_sent_again_on_a_wall_clock_bus_are_left_out_of_the_comparison(
    wall_log: Path, tmp_path: Path
) -> None:
    """A bench played 200 recorded corrections onto the bus during the drive (as canplayer
    does). They are not the gateway's: SecOC refuses them, and --compare pairs what it paired
    without them. Before, it paired 601 logged corrections, and the in-step stretch ended at
    the first replayed one."""
    frames = read_log(wall_log)
    corr = [m for m in frames if m.arbitration_id == CORR_ID]
    again = [
        can.Message(timestamp=m.timestamp + 1.5031, arbitration_id=CORR_ID, data=bytes(m.data),
                    is_extended_id=False)
        for m in corr[50:250]
    ]  # fmt: skip
    played = _write_log(sorted(frames + again, key=lambda m: m.timestamp), tmp_path / "p.log")
    clean = rda("replay", str(wall_log), "--compare")
    out = rda("replay", str(played), "--compare")
    assert out.returncode == 0, out.stderr
    assert "200 GatewayCorrection frames not the gateway's" in out.stdout
    assert _comparison_line(out.stdout) == _comparison_line(clean.stdout)


def _comparison_line(stdout: str) -> str:
    return next(ln for ln in stdout.splitlines() if ln.strip().startswith("compared "))


def test_several_logs_locally_and_on_dask_give_identical_results(
    sync_log: Path, wall_log: Path, tmp_path: Path
) -> None:
    distributed = pytest.importorskip("distributed")
    codec = Codec.default()
    other = tmp_path / "copy.log"
    other.write_bytes(wall_log.read_bytes())
    jobs = [LogJob.from_path(p) for p in (wall_log, sync_log, other)]
    options = ReplayOptions()
    serial = replay_many(jobs, options, with_compare=True, workers=1)
    local = replay_many(jobs, options, with_compare=True, workers=2)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
        protocol="tcp", processes=True,
    ) as cluster:  # fmt: skip
        on_dask = replay_many(jobs, options, with_compare=True, scheduler=cluster.scheduler_address)
    for a, b, c in zip(serial, local, on_dask, strict=True):
        assert a == b == c
    assert serial[1].kind == "sync" and serial[1].bit_exact
    # the same log under another name replays the same
    assert serial[0].cycles == serial[2].cycles and serial[0].sent == serial[2].sent
    assert codec.frame_id(GatewayCorrection) in {f[1] for f in serial[0].sent}


def test_a_lock_step_log_on_dask_is_not_told_of_options_it_was_not_given(
    sync_log: Path, wall_log: Path
) -> None:
    """``--scheduler`` is where the logs run, not an option of the wall-clock replay: the
    lock-step log's note on ``--out`` and ``--compare`` was printed for it all the same."""
    distributed = pytest.importorskip("distributed")
    note = "(a lock-step log: --out and --compare are for wall-clock logs)"
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
        protocol="tcp", processes=False,
    ) as cluster:  # fmt: skip
        plain = rda("replay", str(sync_log), "--scheduler", cluster.scheduler_address)
        both = rda("replay", str(sync_log), str(wall_log), "--compare",
                   "--scheduler", cluster.scheduler_address)  # fmt: skip
    assert plain.returncode == 0 and "bit-exact" in plain.stdout, plain.stdout + plain.stderr
    assert note not in plain.stdout
    assert both.returncode == 0 and note in both.stdout, both.stdout + both.stderr


def test_bad_input_is_one_line(tmp_path: Path, wall_log: Path) -> None:
    assert_usage_error(rda("replay", str(wall_log), "--out", str(tmp_path / "no")), "--out")
    assert_usage_error(rda("replay", str(wall_log), "--workers", "0"), "--workers")
    empty = _write_log(
        [can.Message(timestamp=1.0, arbitration_id=0x510, data=bytes(8))], tmp_path / "e.log"
    )
    assert_usage_error(rda("replay", str(empty), "--compare"), "input frames")


def _active_cycles(stats_path: Path) -> int:
    import json

    # the cycles with a non-zero, active correction: what the log comparison counts
    return int(json.loads(stats_path.read_text())["correcting_cycles"])


@pytest.mark.slow
def test_a_drive_played_with_can_player_into_a_wall_clock_gateway(
    wall_log: Path, tmp_path: Path
) -> None:
    """python-can's own player puts the recorded car's frames on a hub, in real time; a
    wall-clock ``rda gateway`` drives on them. Its ACTIVE cycles match the recording's, and
    the offline replay of the same log agrees with both (counts, with a tolerance: real time)."""
    from rda.remote_hub import RemoteHub

    codec = Codec.default()
    frames = read_log(wall_log)
    input_ids = {codec.frame_id(t) for t in INPUT_TYPES}
    car_only = _write_log([m for m in frames if m.arbitration_id in input_ids], tmp_path / "c.log")
    offline = compare(frames, open_loop(frames, codec), codec)
    stats = tmp_path / "gw.json"
    recorded = tmp_path / "played.log"
    seen = threading.Event()

    class Seen(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            seen.set()

    with RemoteHub() as hub:
        bus = can.Bus(**hub.bus_kwargs)
        writer = can.Logger(str(recorded), channel="hub")
        notifier = can.Notifier(bus, [writer, Seen()])
        gateway = subprocess.Popen(
            [sys.executable, "-m", "rda.cli", "gateway", "--clock", "wall", "--interface",
             "remote", "--channel", hub.url, "--stats-json", str(stats)],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            # the gateway is on the bus once its first frame arrives
            assert seen.wait(60), "the gateway never came onto the bus"
            player = subprocess.run(
                [sys.executable, "-m", "can.player", "-i", "remote", "-c", hub.url,
                 str(car_only)],
                capture_output=True, text=True, timeout=120,
            )  # fmt: skip
            assert player.returncode == 0, player.stderr
            time.sleep(0.1)
        finally:
            gateway.send_signal(signal.SIGINT)
            _, err = gateway.communicate(timeout=30)
            notifier.stop()
            writer.stop()
            bus.shutdown()
    assert gateway.returncode == 0, err
    live = _active_cycles(stats)
    tolerance = max(10, 0.1 * offline.logged_active)
    assert abs(live - offline.logged_active) <= tolerance, (live, offline.logged_active)
    assert abs(live - offline.replayed_active) <= tolerance, (live, offline.replayed_active)
    # and the offline replay of what the hub carried agrees with the live gateway (counts:
    # over the hub a frame is stamped before it is forwarded, so which frames the live
    # gateway had latched cannot be told from the log to the cycle)
    played = read_log(recorded)
    cmp = compare(played, open_loop(played, codec), codec)
    assert abs(cmp.replayed_active - live) <= tolerance
    assert os.path.getsize(recorded) > 0


def test_a_log_done_before_the_loss_keeps_its_result_whatever_its_place() -> None:
    """The worker of the first log was lost, but the second log's task had finished by then
    (another worker): its result is kept, only the first log is ``"lost"``."""
    from concurrent.futures import CancelledError, Future

    from rda.open_loop import OpenLoopResult
    from rda.workers import lost, lost_errors

    lost_first: Future[object] = Future()
    lost_first.set_exception(CancelledError("a's key lost"))
    finished: Future[object] = Future()
    done = OpenLoopResult(name="b.log", kind="wall")
    finished.set_result(done)
    jobs = [LogJob(name, ".log", b"") for name in ("a.log", "b.log")]
    seen: list[str] = []
    results = replay_jobs._collect(
        jobs, [lost_first, finished], lost_errors(), lambda exc: lost("tcp://127.0.0.1:1", exc),
        lambda r: seen.append(r.name),
    )  # fmt: skip
    assert results[0].kind == "lost" and results[1] is done and seen == ["b.log"]
