"""``rda run``, ``rda report`` and ``rda replay`` as a user runs them, and their logs."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import uuid
from pathlib import Path

import can
import pytest

from rda.trace import CSV_COLUMNS
from tests.cli_util import assert_usage_error, rda

SIMULATE_KEYS = (
    "departed", "max_abs_y_cg_m", "max_abs_y_la_m", "max_abs_correction_rad",
    "correction_before_first_unsafe_rad", "residual_correction_rad", "intervention_time_s",
    "y_L_m", "road_border_m",
)  # fmt: skip


def rda_processes() -> set[int]:
    """PIDs of hub and node processes of this project now running."""
    pids = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if any(
            name in cmd
            for name in (b"can_remote", b"rda.hub_logger", b"rda.cli gateway", b"rda.cli vehicle")
        ):
            pids.add(int(entry.name))
    return pids


@pytest.fixture(scope="module")
def fig10_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    d = tmp_path_factory.mktemp("run")
    log, js, png = d / "fig10.log", d / "s.json", d / "p.png"
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig10", "--log", str(log),
        "--summary-json", str(js), "--plot", str(png),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "stayed on the road" in out.stdout and "GatewayCorrection" in out.stdout
    assert png.read_bytes()[:4] == b"\x89PNG"
    return log, json.loads(js.read_text())


def fig2_log(log: Path, inject: str) -> Path:
    """``log``, written by a 3-s fig2 run in one process with the fault ``inject``."""
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig2", "--duration", "3", "--quiet",
        "--inject", inject, "--log", str(log),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    return log


def test_run_summary_has_simulate_keys_frame_counts_and_overruns(fig10_log: tuple) -> None:
    _, s = fig10_log
    for key in (*SIMULATE_KEYS, "frames_per_id", "overruns", "gateway_sent", "vehicle_sent"):
        assert key in s, key
    assert s["departed"] is False
    assert s["correction_before_first_unsafe_rad"] == 0.0
    assert s["frames_per_id"]["0x100 GatewayCorrection"] == 1501  # 1500 cycles + shutdown
    assert s["frames_per_id"]["0x140 CameraLane"] == 375  # 25 Hz for 15 s
    assert s["e2e_errors"] == {}


def test_log_decodes_completely_with_python_can_and_cantools(fig10_log: tuple) -> None:
    log, s = fig10_log
    with can.LogReader(str(log)) as reader:
        frames = list(reader)
    assert len(frames) == s["frames"]
    dbc = Path(__file__).parent.parent / "dbc" / "rda.dbc"
    with log.open() as fh:
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", str(dbc)],
            stdin=fh, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    assert out.returncode == 0, out.stderr
    decoded = [ln for ln in out.stdout.splitlines() if ln.endswith(" ::")]
    assert len(decoded) == len(frames)
    assert "Unknown" not in out.stdout and "error" not in out.stdout.lower()


def test_report_writes_the_simulate_csv_columns(fig10_log: tuple, tmp_path: Path) -> None:
    log, _ = fig10_log
    csv_path = tmp_path / "r.csv"
    out = rda("report", str(log), "--csv", str(csv_path), "--plot", str(tmp_path / "r.png"))
    assert out.returncode == 0, out.stderr
    assert csv_path.read_text().splitlines()[0].split(",")[: len(CSV_COLUMNS)] == list(CSV_COLUMNS)
    assert len(csv_path.read_text().splitlines()) == 1 + 1500


def test_report_leaves_out_the_corrections_the_gateway_did_not_send(tmp_path: Path) -> None:
    """Spoofed 3-deg corrections in the log: ``rda report`` leaves them out as the actuator
    does (it reported a 3.000 deg correction, which no gateway sent); with another key it
    cannot tell genuine from forged, and says so in one line."""
    log = fig2_log(tmp_path / "spoof.log", "spoof@1.5-2.0:angle=3")
    js = tmp_path / "s.json"
    out = rda("report", str(log), "--summary-json", str(js))
    assert out.returncode == 0, out.stderr
    s = json.loads(js.read_text())
    assert s["foreign_corrections"] == 50
    assert 0 < s["max_abs_correction_rad"] < math.radians(1.5)  # the authority at 25 m/s
    assert "50 GatewayCorrection frames not the gateway's" in out.stdout
    env = {**os.environ, "RDA_SECOC_KEY": "00112233445566778899aabbccddeeff"}
    other = subprocess.run(
        [sys.executable, "-m", "rda.cli", "report", str(log)],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert_usage_error(other, "SecOC key")


def test_replay_is_bit_exact(fig10_log: tuple) -> None:
    out = rda("replay", str(fig10_log[0]))
    assert out.returncode == 0, out.stdout
    assert "bit-exact" in out.stdout


def test_a_stalled_gateway_s_log_replays_bit_exactly(fig10_log: tuple, tmp_path: Path) -> None:
    """The replay finds the cycles the logged gateway did not answer and stalls its own
    gateway over them: its deadline supervision, FAULT and restart come out byte for byte."""
    from dbc.codec import Codec
    from rda.logs import read_log
    from rda.replay import stalled_windows

    log = tmp_path / "stall.log"
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig10", "--duration", "8", "--quiet",
        "--inject", "gateway-stall@6.0-6.3", "--log", str(log),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    codec = Codec.default()
    assert stalled_windows(read_log(log), codec) == [(6.0, 6.3)]
    assert stalled_windows(read_log(fig10_log[0]), codec) == []
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "replayed 770 gateway cycles" in out.stdout and "bit-exact" in out.stdout


@pytest.mark.parametrize("kill", ["gateway-kill@1.5-2.0", "gateway-kill@2.5"])
def test_a_killed_gateway_s_log_replays_bit_exactly(kill: str, tmp_path: Path) -> None:
    """Killed and restarted: the replay starts a fresh gateway at the new one's first hello
    (its freshness from the log); killed for good: no last words to replay."""
    log = fig2_log(tmp_path / "kill.log", kill)
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "replayed 250 gateway cycles" in out.stdout and "bit-exact" in out.stdout


def test_a_late_answer_is_an_answer_not_a_stall() -> None:
    """Over a slow link the answer to SimSync(0) may come after SimSync(1): cycle 0 still ran."""
    from dbc.codec import Codec, GatewayCorrection, SimSync
    from rda.replay import stalled_windows

    codec = Codec.default()
    frames = [
        codec.encode(SimSync(0), 0),
        codec.encode(SimSync(1), 1),
        codec.encode(GatewayCorrection(0.0, False, 0), 0),
        codec.encode(GatewayCorrection(0.0, False, 1), 1),
        codec.encode(SimSync(2), 2),
        codec.encode(SimSync(3), 3),
        codec.encode(GatewayCorrection(0.0, False, 3), 2),
    ]
    assert stalled_windows(frames, codec) == [(0.02, 0.03)]


def test_a_restarted_gateway_s_hello_is_not_a_dying_gateway_s_status() -> None:
    """A status after a SimSync no correction answers is a death mid-cycle only if it is a
    cycle's status: an OFF status there is the next gateway's first hello (on vcan0 the HIL
    restart's hello came right after the dead gateway's last SimSync)."""
    from dbc.codec import Codec, Faults, GatewayCorrection, GatewayMode, GatewayStatus, SimSync
    from rda.replay import cut_short_cycles

    codec = Codec.default()

    def status(mode: GatewayMode, counter: int) -> can.Message:
        return codec.encode(GatewayStatus(mode, Faults.NONE, 0, 0.0), counter)

    head = [codec.encode(SimSync(0), 0), codec.encode(GatewayCorrection(0.0, False, 0), 0)]
    hello = [
        *head, codec.encode(SimSync(1), 1), status(GatewayMode.OFF, 0), status(GatewayMode.OFF, 1),
        codec.encode(SimSync(2), 2), status(GatewayMode.INIT, 2),
        codec.encode(GatewayCorrection(0.0, False, 2), 0),
    ]  # fmt: skip
    assert cut_short_cycles(hello, codec) == []
    dying = [*head, codec.encode(SimSync(1), 1), status(GatewayMode.ACTIVE, 0)]
    assert cut_short_cycles(dying, codec) == [1]
    restarted = [*dying, *hello[3:]]
    assert cut_short_cycles(restarted, codec) == [1]


def test_replay_finds_a_tampered_correction(fig10_log: tuple, tmp_path: Path) -> None:
    lines = fig10_log[0].read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if " 100#" in ln and k > 2000)
    head, data = lines[i].rsplit("#", 1)
    lines[i] = f"{head}#{data[:4]}FF{data[6:]}"  # one byte of the angle
    bad = tmp_path / "tampered.log"
    bad.write_text("\n".join(lines) + "\n")
    out = rda("replay", str(bad))
    assert out.returncode == 1
    assert "mismatch" in out.stdout and "MISMATCHES" in out.stdout


def test_a_frame_missing_from_the_log_is_one_mismatch(fig10_log: tuple, tmp_path: Path) -> None:
    """The replay aligns the frames as a diff does: one GatewayStatus deleted from the log is
    reported once, as a frame only the replay has, not as every frame after it."""
    lines = fig10_log[0].read_text().splitlines()
    i = next(k for k, ln in enumerate(lines) if " 300#" in ln and k > 2000)
    bad = tmp_path / "missing.log"
    bad.write_text("\n".join(lines[:i] + lines[i + 1 :]) + "\n")
    out = rda("replay", str(bad))
    assert out.returncode == 1
    assert ": 1 MISMATCHES" in out.stdout and "logged:   (none)" in out.stdout


def _without(lines: list[str], drop: list[int], path: Path) -> Path:
    path.write_text("\n".join(ln for k, ln in enumerate(lines) if k not in drop) + "\n")
    return path


def test_a_correction_missing_from_the_log_is_one_mismatch(
    fig10_log: tuple, tmp_path: Path
) -> None:
    """A missing answer is not taken for a stall: the corrections' SecOC freshness counts
    the ones sent, so the replay runs those cycles and reports each missing answer once (the
    replay taking them for stalls gave 1151 mismatches for one of them)."""
    lines = fig10_log[0].read_text().splitlines()
    one = next(k for k, ln in enumerate(lines) if " 100#" in ln and k > 2000)
    five = [k for k, ln in enumerate(lines) if " 100#" in ln and k > 4000][:5]
    out = rda("replay", str(_without(lines, [one], tmp_path / "one.log")))
    assert out.returncode == 1
    assert ": 1 MISMATCHES" in out.stdout and "1 answers missing from the log" in out.stdout
    assert "replayed 1500 gateway cycles" in out.stdout
    out = rda("replay", str(_without(lines, five, tmp_path / "five.log")))
    assert out.returncode == 1
    assert ": 5 MISMATCHES" in out.stdout and "5 answers missing from the log" in out.stdout


def test_a_simsync_missing_from_the_log_is_put_back(fig10_log: tuple, tmp_path: Path) -> None:
    """Its answer shows the gateway got it; it holds only its cycle and E2E counter, so the
    replay puts it back and stays bit-exact (without it: 711 mismatches)."""
    from dbc.codec import Codec
    from rda.logs import read_log
    from rda.replay import restore_syncs

    lines = fig10_log[0].read_text().splitlines()
    gone = next(k for k, ln in enumerate(lines) if " 500#" in ln and k > 5000)
    log = _without(lines, [gone], tmp_path / "nosync.log")
    codec = Codec.default()
    restored, cycles = restore_syncs(read_log(log), codec)
    original = read_log(fig10_log[0])
    assert len(cycles) == 1
    assert [bytes(m.data) for m in restored] == [bytes(m.data) for m in original]
    assert restore_syncs(original, codec)[1] == []
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "1 SimSyncs missing from the log" in out.stdout and "bit-exact" in out.stdout


def test_a_gateway_killed_between_its_status_and_its_answer_replays(tmp_path: Path) -> None:
    """Over two processes a SIGKILL can land mid-cycle: the status sent, the correction not.
    Made here from an in-process kill at 1.51 s by taking the last cycle's (150's, a status
    cycle) correction out: the replay runs that cycle, keeps all but its answer, names it,
    and is bit-exact, with the restart after it. The same correction missing while the
    gateway lived on is a missing answer (a mismatch), not a death."""
    from dbc.codec import Codec, GatewayCorrection
    from rda.logs import read_log
    from rda.replay import cut_short_cycles

    log = fig2_log(tmp_path / "kill.log", "gateway-kill@1.51-2.0")
    codec = Codec.default()
    frames = read_log(log)
    answers = [
        i for i, m in enumerate(frames)
        if m.arbitration_id == codec.frame_id(GatewayCorrection)
        and codec.decode(m).frame.sync_cycle == 150  # type: ignore[union-attr]
    ]  # fmt: skip
    assert len(answers) == 1 and frames[answers[0] - 1].arbitration_id == 0x300
    lines = log.read_text().splitlines()
    cut = _without(lines, answers, tmp_path / "cut.log")
    assert cut_short_cycles(read_log(cut), codec) == [150]
    assert cut_short_cycles(frames, codec) == []
    out = rda("replay", str(cut))
    assert out.returncode == 0, out.stdout
    assert "cycle 150: the logged gateway died after its status" in out.stdout
    assert "bit-exact" in out.stdout
    status_cycle = next(k for k, ln in enumerate(lines) if " 100#" in ln and k > 300
                        and " 300#" in lines[k - 1])  # fmt: skip
    lived_on = _without(lines, [status_cycle], tmp_path / "lived.log")
    assert cut_short_cycles(read_log(lived_on), codec) == []
    out = rda("replay", str(lived_on))
    assert out.returncode == 1 and ": 1 MISMATCHES" in out.stdout


@pytest.mark.parametrize("attack", ["spoof@1.5-2.0", "replay@1.5-2.0", "flood@1.5-2.0:id=0x100"])
def test_a_log_with_a_third_participant_s_corrections_replays_bit_exactly(
    attack: str, tmp_path: Path
) -> None:
    """Forged corrections, genuine ones sent again, a flood on the correction's ID: none is
    the gateway's, and the replay leaves them out as the actuator does, by SecOC (before,
    each was a mismatch: 40-1000 of them)."""
    log = fig2_log(tmp_path / "attack.log", attack)
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "GatewayCorrection frames not the gateway's" in out.stdout
    assert "replayed 300 gateway cycles" in out.stdout and "bit-exact" in out.stdout


def test_old_frames_sent_again_as_a_restarted_gateway_starts_are_left_out(
    tmp_path: Path,
) -> None:
    """A replay attack of frames recorded 2 s earlier, begun as a restarted gateway says its
    first hello: the first correction after the hello is an old one. The replay's SecOC
    receiver starts at the first that answers a SimSync of now, not at that one, which
    would have put it 200 frames behind the gateway (114 mismatches before)."""
    log = tmp_path / "attack.log"
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig2", "--duration", "3.5", "--quiet",
        "--inject", "replay@2.5-3.5:from=0.3", "--inject", "gateway-kill@2.0-2.5",
        "--log", str(log),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "100 GatewayCorrection frames not the gateway's" in out.stdout
    assert "bit-exact" in out.stdout


@pytest.mark.parametrize(
    "faults",
    [
        ["flood@0.52-0.98:id=0x100,n=3", "gateway-kill@1.21-1.35"],
        ["out-of-range@0.75-1.34", "speed-loss@1.86-2.17", "replay@2.31-2.55:from=0.2",
         "gateway-kill@2.85"],
        ["nan@0.59-0.71", "crc-burst@1.13-1.43", "replay@1.57-1.94:from=0.2",
         "gateway-stall@2.02-2.3"],
        ["spoof@0.78-0.88", "flood@1.36-1.94", "flood@2.25-2.41:id=0x100,n=3",
         "gateway-kill@2.59-2.71"],
    ],
    ids=["flood-kill", "replay-kill-for-good", "replay-stall", "spoof-flood-kill"],
)  # fmt: skip
def test_logs_of_several_faults_replay_bit_exactly(faults: list[str], tmp_path: Path) -> None:
    """Faults of the car, attacks and the gateway's own faults in one run (four of 45 random
    mixes tried in one process and 22 over the hub on 2026-12-24, every one bit-exact)."""
    log = tmp_path / "mix.log"
    inject = [a for spec in faults for a in ("--inject", spec)]
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig2", "--duration", "4", "--quiet",
        *inject, "--log", str(log),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "bit-exact" in out.stdout


def test_a_log_made_with_another_key_is_a_one_line_error(fig10_log: tuple) -> None:
    env = {**os.environ, "RDA_SECOC_KEY": "00112233445566778899aabbccddeeff"}
    out = subprocess.run(
        [sys.executable, "-m", "rda.cli", "replay", str(fig10_log[0])],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert_usage_error(out, "SecOC key")


def test_the_replay_names_the_gaps_in_the_log_s_inputs(fig10_log: tuple, tmp_path: Path) -> None:
    """One SteeringAngle deleted from the log: the gateway had it, the replay has not. The
    replay says where the log's inputs skip a counter; a crc-burst's refused frames show
    there too, and that log still replays bit-exactly (the gateway refused them as well)."""
    lines = fig10_log[0].read_text().splitlines()
    gone = next(k for k, ln in enumerate(lines) if " 110#" in ln and k > 3000)
    out = rda("replay", str(_without(lines, [gone], tmp_path / "nosteer.log")))
    assert "E2E counter gaps in the log's inputs: SteeringAngle 1" in out.stdout
    assert "gaps" not in rda("replay", str(fig10_log[0])).stdout
    log = fig2_log(tmp_path / "crc.log", "crc-burst@1.5-2.0")
    out = rda("replay", str(log))
    assert out.returncode == 0, out.stdout
    assert "gaps in the log's inputs: SteeringAngle" in out.stdout and "bit-exact" in out.stdout


def test_a_negative_max_report_is_a_one_line_error(fig10_log: tuple) -> None:
    assert_usage_error(rda("replay", str(fig10_log[0]), "--max-report", "-1"), "--max-report")


def test_replay_with_the_wrong_method_mismatches(fig10_log: tuple) -> None:
    assert rda("replay", str(fig10_log[0]), "--method", "direct").returncode == 1


def test_two_process_run_over_the_remote_hub_leaves_nothing_running(tmp_path: Path) -> None:
    before = rda_processes()
    js = tmp_path / "s.json"
    out = rda(
        "run", "--transport", "remote", "--scenario", "fig9", "--duration", "3",
        "--log", str(tmp_path / "r.log"), "--summary-json", str(js),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    s = json.loads(js.read_text())
    assert s["transport"] == "remote"
    assert s["frames_per_id"]["0x500 SimSync"] == 300
    assert s["gateway_sent"]["GatewayCorrection"] == 301
    assert rda_processes() <= before


def test_a_gateway_process_killed_for_good_is_reported_and_its_log_replays(
    tmp_path: Path,
) -> None:
    """Over two processes a SIGKILLed gateway leaves no stats: the run still reports, from the
    log, and exits 0 (it was a traceback), its log replays, and nothing is left running."""
    before = rda_processes()
    log, js = tmp_path / "k.log", tmp_path / "s.json"
    out = rda(
        "run", "--transport", "remote", "--scenario", "fig2", "--duration", "2", "--quiet",
        "--inject", "gateway-kill@0.84", "--log", str(log), "--summary-json", str(js),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    s = json.loads(js.read_text())
    answered = s["frames_per_id"]["0x100 GatewayCorrection"]
    assert s["gateway_sent"] == {}
    # the SIGKILL goes out as the logger sees SimSync 84, which the gateway may answer first
    assert answered in (84, 85)
    assert f"{200 - answered} cycles unanswered" in out.stdout
    out = rda("replay", str(log))
    assert out.returncode == 0 and "bit-exact" in out.stdout, out.stdout
    assert rda_processes() <= before


def test_failed_start_of_a_node_is_one_line_and_leaves_no_orphans(tmp_path: Path) -> None:
    bank = json.loads(
        (Path(__file__).parent.parent / "gateway/data/controller_bank.json").read_text()
    )
    for band in bank["bands"]:
        band["discrete"]["dt"] = 0.02  # the gateway refuses a controller not at its 10 ms
    bad = tmp_path / "k.json"
    bad.write_text(json.dumps(bank))
    before = rda_processes()
    out = rda(
        "run", "--transport", "remote", "--scenario", "fig9", "--duration", "1",
        "--controller", str(bad), "--log", str(tmp_path / "x.log"),
    )  # fmt: skip
    assert_usage_error(out, "gateway")
    assert rda_processes() <= before


@pytest.mark.parametrize(
    ("args", "needles"),
    [
        (["gateway", "--interface", "nosuchbus", "--channel", "x"], ["nosuchbus"]),
        (["vehicle", "--interface", "socketcan", "--channel", "vcan9"], ["socketcan"]),
        (["run", "--transport", "socketcan", "--channel", "vcan9"], ["socketcan"]),
        (["report", "/nonexistent/run.log"], ["does not exist"]),
        (["replay", "/nonexistent/run.log"], ["does not exist"]),
        (["run", "--scenario", "nope"], ["unknown scenario"]),
        (["gateway", "--deadline-fault", "20"], ["--deadline-fault", "M/W", "'20'"]),
        (["gateway", "--deadline-fault", "100/100"], ["--deadline-fault", "0 <= M < W"]),
        (["gateway", "--deadline-fault", "20/10000000000000000000000"], ["W <= 10000"]),
        (["run", "--transport", "virtual", "--duration", "inf"], ["--duration in (0, 1e+07] s"]),
        (["design", "--dt", "inf"], ["--dt in [0.001, 1] s", "inf"]),
        (["bench", "--quick", "--cycles-seconds", "inf"], ["--cycles-seconds > 0 s and finite"]),
        (["campaign", "--n", "10000000000000"], ["--n must be <= 10000000"]),
        (["run", "--inject", "camera-dropout@-1"], ["START as seconds >= 0", "negative"]),
        # checked after the run, its summary lost
        (["gateway", "-i", "virtual", "--stats-json", "/tmp"], ["--stats-json /tmp", "a folder"]),
        (["vehicle", "-i", "virtual", "--stats-json", "/etc/passwd/x"], ["is a file, not a"]),
        (["gateway", "-i", "virtual", "-b", "-5"], ["--bitrate a positive bit rate", "-5"]),
        # where --debug goes, and which command's help
        (["design", "--debug"], ["rda design:", "--debug goes before the command"]),
        (["hil", "--bogus"], ["rda hil: error: unrecognized arguments: --bogus", "hil --help"]),
        # a window the run never reaches: its report was NaN (not JSON) and "LEFT THE ROAD"
        (
            [
                "run", "--transport", "virtual", "--scenario", "fig2", "--duration", "2",
                "--inject", "camera-dropout@2.0-3",
            ],
            ["camera-dropout@2.0-3", "at or after the run's end", "below the run's 2 s"],
        ),
        (
            ["run", "--transport", "virtual", "--scenario", "fig2", "--inject", "spoof@50"],
            ["spoof@50", "below the run's 6 s"],
        ),
    ],
)
def test_bad_input_is_one_line_exit_2(args: list[str], needles: list[str]) -> None:
    assert_usage_error(rda(*args, timeout=60), *needles)


def test_the_gateways_deadline_supervision_is_set_from_the_command_line(tmp_path: Path) -> None:
    stats = tmp_path / "gateway.json"
    out = rda(
        "gateway", "--deadline-fault", "3/10", "--duration", "0.05", "--interface", "virtual",
        "--channel", f"rda-{uuid.uuid4().hex[:8]}", "--stats-json", str(stats), timeout=60,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    deadlines = json.loads(stats.read_text())["deadlines"]
    # the settings, not the count: a real-time run on a loaded machine may skip cycles
    assert (deadlines["max_missed"], deadlines["window_cycles"]) == (3, 10)
    assert isinstance(deadlines["fault_cycles"], int)
    assert "cycles in deadline fault" in out.stderr + out.stdout


@pytest.mark.parametrize("transport", ["virtual", "remote"])
def test_rda_run_hands_the_deadline_supervision_to_its_gateway(
    tmp_path: Path, transport: str
) -> None:
    """In this process and as a process of its own (``node_argv``)."""
    summary = tmp_path / "s.json"
    out = rda(
        "run", "--transport", transport, "--clock", "wall", "--scenario", "fig2",
        "--duration", "0.3", "--deadline-fault", "3/10", "--log", str(tmp_path / "r.log"),
        "--summary-json", str(summary), "--quiet", timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    deadlines = json.loads(summary.read_text())["gateway_deadlines"]
    assert (deadlines["max_missed"], deadlines["window_cycles"]) == (3, 10)


def test_rda_run_says_what_a_stall_cost(tmp_path: Path) -> None:
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig10", "--duration", "8", "--quiet",
        "--inject", "gateway-stall@6.0-6.3", "--log", str(tmp_path / "r.log"),
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    line = (
        "gateway deadlines: 30 cycles stalled (injected), 80 cycles in FAULT (more than 20 of 100"
    )
    assert line in out.stdout
    assert "gateway-stall@6.0-6.3" in out.stdout  # its row in the fault report


def test_node_argv_passes_the_deadline_supervision_on() -> None:
    from rda.wiring import NodePlan, node_argv

    argv = node_argv("gateway", NodePlan(clock="wall", deadline_fault=(3, 10)), [])
    assert argv[argv.index("--deadline-fault") + 1] == "3/10"
    assert "--deadline-fault" not in node_argv("gateway", NodePlan(), [])


def test_gateway_without_any_bus_configuration(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    env["HOME"] = str(tmp_path)  # no ~/.canrc
    out = subprocess.run(
        [sys.executable, "-m", "rda.cli", "gateway"], capture_output=True, text=True,
        timeout=60, env=env, cwd=tmp_path,
    )  # fmt: skip
    assert_usage_error(out)


def test_corrupt_log_and_bad_dbc(tmp_path: Path) -> None:
    junk = tmp_path / "junk.log"
    junk.write_text("this is not a candump log\n(12) vcan0 ZZZ#GG\n")
    assert_usage_error(rda("report", str(junk)), "junk.log")
    assert_usage_error(rda("replay", str(junk)), "junk.log")
    dbc = tmp_path / "bad.dbc"
    dbc.write_text("BO_ what is this\n")
    log = tmp_path / "ok.log"
    log.write_text("(1.0) vcan0 100#0000000000000000\n")
    assert_usage_error(rda("report", str(log), "--dbc", str(dbc)), "bad.dbc")


@pytest.mark.parametrize("transport", ["virtual", "remote"])
def test_a_log_python_can_cannot_write_and_read_is_one_line_before_anything_starts(
    tmp_path: Path, transport: str
) -> None:
    before = rda_processes()
    bad = str(tmp_path / "r.xyz")
    out = rda("run", "--transport", transport, "--duration", "0.1", "--log", bad)
    assert_usage_error(out, "--log", "r.xyz", ".blf", ".log", "but got .xyz")
    (tmp_path / "file").write_text("")
    out = rda("run", "--transport", transport, "--duration", "0.1",
              "--log", str(tmp_path / "file" / "r.log"))  # fmt: skip
    assert_usage_error(out, "--log", "cannot write it")
    assert rda_processes() <= before
    assert not (tmp_path / "r.xyz").exists()


def test_a_compressed_log_is_written_and_read_back(tmp_path: Path) -> None:
    log = tmp_path / "new" / "r.log.gz"
    out = rda("run", "--transport", "virtual", "--scenario", "fig9", "--duration", "0.5",
              "--log", str(log), "--summary-json", str(tmp_path / "s.json"))  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["frames_per_id"]["0x500 SimSync"] == 50
    assert len(list(can.LogReader(str(log)))) == summary["frames"]


@pytest.mark.parametrize(
    "command",
    [
        ("run", "--transport", "virtual", "--duration", "0.1"),
        ("simulate", "--scenario", "fig9", "--duration", "0.1"),
        ("report", "LOG"),
    ],
    ids=["run", "simulate", "report"],
)
def test_an_output_that_cannot_be_written_is_one_line_before_the_work(
    tmp_path: Path, command: tuple[str, ...], fig10_log: tuple
) -> None:
    """--plot in a format matplotlib does not write, --summary-json or --csv where no file
    can be: exit 2 and one line, before the run or the simulation (once a traceback after
    it)."""
    args = [str(fig10_log[0]) if a == "LOG" else a for a in command]
    (tmp_path / "file").write_text("")
    out = rda(*args, "--plot", str(tmp_path / "p.xyz"))
    assert_usage_error(out, "--plot", "p.xyz", ".png", ".svg", "but got .xyz")
    out = rda(*args, "--summary-json", str(tmp_path / "file" / "s.json"))
    assert_usage_error(out, "--summary-json", "cannot write it")
    if command[0] != "run":
        out = rda(*args, "--csv", str(tmp_path))
        assert_usage_error(out, "--csv", "it is a folder")
    assert not (tmp_path / "p.xyz").exists()


def test_ctrl_c_of_a_run_over_the_hub_keeps_a_whole_log(tmp_path: Path) -> None:
    """The hub writes the log: Ctrl-C of `rda run` stops the nodes, then the hub, which
    closes the log with everything on the bus, the gateway's last words included."""
    import signal

    from dbc.codec import Codec, GatewayMode, GatewayStatus

    log = tmp_path / "r.log"
    before = rda_processes()
    proc = subprocess.Popen(
        [sys.executable, "-m", "rda.cli", "run", "--transport", "remote", "--clock", "wall",
         "--scenario", "fig10", "--log", str(log)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    try:
        assert proc.stderr is not None
        for line in proc.stderr:  # progress: "  ..   1.02 / 15 s elapsed (wall clock)"
            if "elapsed" in line and float(line.split()[1]) >= 1.0:
                break
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130 and "Traceback" not in err, err
    codec = Codec.default()
    decoded = [codec.decode(m) for m in can.LogReader(str(log))]
    statuses = [d.frame for d in decoded if d is not None and d.frame_type is GatewayStatus]
    assert len(decoded) > 300 and all(d is not None and d.crc_ok for d in decoded)
    assert statuses[-1].mode is GatewayMode.OFF  # the gateway's last words are in the log
    assert rda_processes() <= before


@pytest.mark.parametrize(
    "how",
    [
        ["--transport", "virtual"],  # one thread: the log is written as frames are sent
        ["--transport", "virtual", "--inject", "gateway-kill@1.0-1.2"],  # threads: a receiver
        ["--transport", "remote"],  # the hub writes it
    ],
)
def test_a_log_the_disk_refuses_mid_run_is_one_line_and_leaves_no_process(
    tmp_path: Path, how: list[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The log's path passes the checks before the run (a file that can be opened), but the
    disk refuses what is written (``/dev/full``: ENOSPC), later, while the nodes run. The
    run goes on and ends; then one line says the log is incomplete, exit status 2, with no
    traceback and no misleading "bus lost" (the hub kept serving the bus)."""
    monkeypatch.setenv("RDA_SECOC_KEY", "00112233445566778899aabbccddeeff")  # no key warning
    full = tmp_path / "full.log"
    full.symlink_to("/dev/full")
    before = rda_processes()
    out = rda("run", *how, "--scenario", "fig10", "--duration", "2", "--log", str(full))
    assert_usage_error(out, "cannot write the log", str(full), "No space left on device")
    assert "bus lost" not in out.stderr
    assert rda_processes() <= before


def test_a_log_without_the_cars_truth_or_its_camera_says_what_it_cannot_tell(
    tmp_path: Path, fig10_log: tuple
) -> None:
    """A real car's log has no SimTruth: the report said "stayed on the road" and a
    correction "before the driver's path was unsafe" it cannot know. Without CameraLane it
    printed numpy's All-NaN warning and "max |y_la| nan m". And NaN is not JSON."""
    log, _ = fig10_log
    lines = log.read_text().splitlines(keepends=True)
    no_truth, no_camera = tmp_path / "no-truth.log", tmp_path / "no-camera.log"
    no_truth.write_text("".join(line for line in lines if " 510#" not in line))
    no_camera.write_text("".join(line for line in lines if " 140#" not in line))
    js = tmp_path / "s.json"
    out = rda("report", str(no_truth), "--summary-json", str(js))
    assert out.returncode == 0, out.stderr
    assert "the car's position is not in the log (no SimTruth frames)" in out.stdout
    assert "before the driver's path was unsafe n/a (no SimTruth)" in out.stdout
    assert "stayed on the road" not in out.stdout
    s = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert s["departed"] is None and s["max_abs_y_cg_m"] is None
    assert s["correction_before_first_unsafe_rad"] is None
    out = rda("report", str(no_camera), "--summary-json", str(js))
    assert out.returncode == 0, out.stderr
    assert "no CameraLane value" in out.stdout and "All-NaN" not in out.stderr
    s = json.loads(js.read_text(), parse_constant=lambda c: pytest.fail(f"{c} in the JSON"))
    assert s["max_abs_y_la_m"] is None and s["departed"] is False


def test_a_repeated_input_frame_is_not_counted_as_fifteen_lost(fig10_log: tuple) -> None:
    """An input frame logged twice has the counter of the one before it: the replay named
    that a gap of 15 lost frames."""
    from dbc.codec import Codec
    from rda.logs import read_log
    from rda.replay import input_gaps

    log, _ = fig10_log
    frames = read_log(log)
    steering = [i for i, m in enumerate(frames) if m.arbitration_id == 0x110]
    i = steering[150]
    assert input_gaps(frames, Codec.default()) == {}
    repeated = [*frames[: i + 1], frames[i], *frames[i + 1 :]]
    assert input_gaps(repeated, Codec.default()) == {}
    gone = set(steering[150:153])  # three in a row
    gaps = input_gaps([m for j, m in enumerate(frames) if j not in gone], Codec.default())
    assert list(gaps) == ["SteeringAngle"] and [n for _, n in gaps["SteeringAngle"]] == [3]


def test_a_log_of_two_runs_in_one_file_is_named(fig10_log: tuple, tmp_path: Path) -> None:
    """``cat a.log a.log``: the replay gave 37 mismatches and the report an acting time
    longer than the log, with no word of why. A lock-step run in one process takes
    milliseconds of wall time, so its SimSync cycle going back tells, not its time."""
    text = fig10_log[0].read_text()
    twice = tmp_path / "twice.log"
    twice.write_text(text + text)
    line = "(its time or its SimSync cycle goes back): more than one run in one file?"
    assert line in rda("replay", str(twice)).stdout
    assert line in rda("report", str(twice)).stdout
    assert "starts again" not in rda("report", str(fig10_log[0])).stdout


def test_a_simsync_twice_in_a_row_is_named(fig10_log: tuple, tmp_path: Path) -> None:
    """The replayed gateway runs a cycle for each copy; only the note says why every
    answer after it is one cycle off (once 166 mismatches and nothing else)."""
    lines = fig10_log[0].read_text().splitlines()
    i = [k for k, ln in enumerate(lines) if " 500#" in ln][150]
    doubled = tmp_path / "doubled.log"
    doubled.write_text("\n".join([*lines[: i + 1], lines[i], *lines[i + 1 :]]) + "\n")
    out = rda("replay", str(doubled))
    assert out.returncode == 1
    assert "1 SimSyncs twice in a row in the log (cycle 150)" in out.stdout


def test_a_restart_without_its_hello_is_named(tmp_path: Path) -> None:
    """The replay finds a restarted gateway by its OFF hello. Over two processes a gateway
    may read a SimSync before its first hello and send none (1 run of 13 in a sweep); the
    replay then gave ~115 mismatches and no word. Here the hello is taken out of the log."""
    log = fig2_log(tmp_path / "kill.log", "gateway-kill@1.5-2.0")
    lines = log.read_text().splitlines()
    hellos = [k for k, ln in enumerate(lines) if " 300#" in ln and ln.split("#")[1][4:6] == "0F"]
    assert len(hellos) == 2  # the first gateway's, the restarted one's
    out = rda("replay", str(_without(lines, [hellos[1]], tmp_path / "no-hello.log")))
    assert "the gateway says INIT again at cycle 200 with no OFF hello before it" in out.stdout
    assert "INIT again" not in rda("replay", str(log)).stdout


def test_a_log_whose_first_hellos_were_not_logged_replays_bit_exactly(
    fig10_log: tuple, tmp_path: Path
) -> None:
    """A logger started a little after the gateway misses its first hellos, and each of them
    advanced the status's alive counter: every status of the replay then differed from the
    log's by one (34 mismatches in fig2). The replay now starts its gateway's counter where
    the log's first status says it stood."""
    lines = fig10_log[0].read_text().splitlines()
    statuses = [k for k, ln in enumerate(lines) if " 300#" in ln]
    first_sync = next(k for k, ln in enumerate(lines) if " 500#" in ln)
    hellos = [k for k in statuses if k < first_sync]
    assert hellos, "a lock-step log starts with the gateway's hellos"
    late = _without(lines, hellos[:1], tmp_path / "late-logger.log")
    out = rda("replay", str(late))
    assert out.returncode == 0 and "bit-exact" in out.stdout, out.stdout
    if len(hellos) > 1:  # and with none of its hellos at all
        out = rda("replay", str(_without(lines, hellos, tmp_path / "later.log")))
        assert out.returncode == 0 and "bit-exact" in out.stdout, out.stdout


def test_the_mismatches_are_numbered_in_order(fig10_log: tuple, tmp_path: Path) -> None:
    """Two mismatches can share a place in the logged frames (a frame missing against one
    sent, and the next against none): numbered by place, one read "mismatch #1" twice."""
    short = tmp_path / "short.log"
    short.write_text("".join(fig10_log[0].read_text().splitlines(keepends=True)[:7]))
    out = rda("replay", str(short))
    numbers = [ln.split()[1] for ln in out.stdout.splitlines() if ln.startswith("mismatch ")]
    assert numbers == [str(n) for n in range(1, len(numbers) + 1)], out.stdout


def test_an_output_never_replaces_the_log_or_another_output(
    tmp_path: Path, fig10_log: tuple
) -> None:
    """``rda report LOG --summary-json LOG`` replaced the log with its JSON, and ``rda run
    --log X --summary-json X`` the log just written."""
    log = tmp_path / "copy.log"
    log.write_bytes(fig10_log[0].read_bytes())
    for option in ("--csv", "--summary-json"):
        out = rda("report", str(log), option, str(log))
        assert_usage_error(out, option, "is also the log it reads")
    assert log.read_bytes() == fig10_log[0].read_bytes()
    twice = str(tmp_path / "x.log")
    out = rda("run", "--transport", "virtual", "--duration", "0.1", "--log", twice,
              "--summary-json", twice)  # fmt: skip
    assert_usage_error(out, "--summary-json", "is also --log")


def test_a_run_over_the_hub_says_it_uses_the_development_key(tmp_path: Path) -> None:
    """Its nodes used the public key out of sight: only an in-process run said so."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RDA_SECOC_KEY")}
    out = subprocess.run(
        [sys.executable, "-m", "rda.cli", "run", "--transport", "remote", "--scenario", "fig2",
         "--duration", "0.2", "--quiet", "--log", str(tmp_path / "r.log")],
        capture_output=True, text=True, timeout=120, env=env,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stderr.count("SecOC uses the built-in development key") == 1, out.stderr


def test_a_missing_log_among_several_is_named_and_the_others_replay(
    tmp_path: Path, fig10_log: tuple
) -> None:
    out = rda("replay", str(fig10_log[0]), str(tmp_path / "missing.log"), str(tmp_path))
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    assert "fig10.log: lock step, 1500 cycles" in out.stdout and "bit-exact" in out.stdout
    assert f"{tmp_path / 'missing.log'}: NOT REPLAYED: log file" in out.stdout
    assert f"{tmp_path}: NOT REPLAYED: log file {tmp_path} is a directory" in out.stdout
    assert "2 of 3 logs could not be replayed" in out.stderr


def test_replay_out_is_a_folder_it_can_write_in(tmp_path: Path, fig10_log: tuple) -> None:
    """Checked before the replay: /proc was a FileNotFoundError after it."""
    log = str(fig10_log[0])
    assert_usage_error(rda("replay", log, "--out", "/proc"), "--out /proc: cannot write in it")
    assert_usage_error(rda("replay", log, "--out", log), "expected an existing folder", "is a file")
