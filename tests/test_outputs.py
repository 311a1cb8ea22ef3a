"""rda/outputs.py: an output path is checked before the work, and the check leaves no trace."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rda.outputs import check_output_file, check_output_folder, log_formats
from rda_base.errors import UsageError


def test_the_check_leaves_an_existing_file_as_it_was_and_creates_none(tmp_path: Path) -> None:
    old = tmp_path / "old.log"
    old.write_text("kept\n")
    check_output_file("--log", old, log_formats())
    assert old.read_text() == "kept\n"
    new = tmp_path / "deeper" / "new.log"
    check_output_file("--log", new, log_formats())
    assert not new.exists() and new.parent.is_dir()  # the folder is made, the file is not


@pytest.mark.parametrize(
    ("name", "compressed", "ok"),
    [("r.log", False, True), ("r.LOG", False, True), ("r.log.gz", True, True),
     ("r.log.gz", False, False), ("r.gz", True, False), ("r", False, False)],
)  # fmt: skip
def test_formats_are_read_from_the_suffix(
    tmp_path: Path, name: str, compressed: bool, ok: bool
) -> None:
    path = tmp_path / name
    if ok:
        check_output_file("--log", path, log_formats(), compressed=compressed)
    else:
        with pytest.raises(UsageError, match="expected a file ending in"):
            check_output_file("--log", path, log_formats(), compressed=compressed)


def test_a_folder_is_not_a_file_and_a_file_is_not_a_folder(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="it is a folder"):
        check_output_file("--csv", tmp_path)
    (tmp_path / "f").write_text("")
    with pytest.raises(UsageError, match="it is a file"):
        check_output_folder("--plot", tmp_path / "f")
    check_output_folder("--plot", tmp_path / "plots")
    assert (tmp_path / "plots").is_dir() and not any((tmp_path / "plots").iterdir())


def test_a_gzipped_log_is_only_of_a_format_python_can_gzips(tmp_path: Path) -> None:
    from rda.outputs import check_outputs

    check_outputs(log=tmp_path / "r.log.gz")
    with pytest.raises(UsageError, match="expected a file ending in"):
        check_outputs(log=tmp_path / "r.db.gz")  # SQLite: python-can cannot gzip it


@pytest.mark.parametrize(
    ("command", "option", "name"),
    [
        (["simulate", "--scenario", "fig10"], "--csv", "s.csv"),
        (["simulate", "--scenario", "fig10"], "--plot", "s.png"),
        (["simulate", "--scenario", "fig10"], "--summary-json", "s.json"),
        (["run", "--transport", "virtual", "--scenario", "fig9", "--duration", "1"],
         "--summary-json", "r.json"),
    ],
)  # fmt: skip
def test_an_output_the_disk_refuses_after_the_work_is_one_line_naming_it(
    tmp_path: Path, command: list[str], option: str, name: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A path that passes the checks, on a disk that refuses the bytes (``/dev/full``)."""
    from tests.cli_util import assert_usage_error, rda

    monkeypatch.setenv("RDA_SECOC_KEY", "00112233445566778899aabbccddeeff")  # no key warning

    full = tmp_path / name
    full.symlink_to("/dev/full")
    extra = ["--log", str(tmp_path / "r.log")] if command[0] == "run" else []
    out = rda(*command, *extra, option, str(full))
    assert_usage_error(out, option, str(full), "cannot write it", "No space left on device")


def test_only_what_the_machine_refuses_to_store_is_turned_into_one_line(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """busnode.cli.dispatch: ENOSPC, EROFS, ... from anywhere in a command are one line and
    status 2 (--debug: the traceback too); any other OSError keeps its traceback."""
    import argparse
    import errno

    from busnode.cli import dispatch

    def raising(code: int) -> argparse.ArgumentParser:
        parser = argparse.ArgumentParser(prog="x")
        parser.add_argument("--debug", action="store_true")

        def func(_: argparse.Namespace) -> int:
            raise OSError(code, os.strerror(code), "/some/out.csv")

        parser.set_defaults(func=func)
        return parser

    assert dispatch(raising(errno.ENOSPC), [], "x") == 2
    err = capsys.readouterr().err
    assert err == "x: error: cannot write an output: /some/out.csv: No space left on device\n"
    assert dispatch(raising(errno.EROFS), ["--debug"], "x") == 2
    assert "Traceback" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError):
        dispatch(raising(errno.ENOENT), [], "x")


def test_mf4_without_asammdf_is_a_one_line_error_before_the_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """python-can's MF4 writer needs asammdf; without it a run ended in its traceback."""
    import rda.outputs as outputs
    from rda.outputs import check_outputs

    monkeypatch.setattr(outputs, "_mf4_available", lambda: False)
    assert ".mf4" not in log_formats()
    with pytest.raises(UsageError, match="asammdf"):
        check_outputs(log=tmp_path / "r.mf4")


@pytest.mark.parametrize("suffix", [*log_formats(), ".log.gz"])
def test_every_log_format_holds_every_frame_and_replays(suffix: str, tmp_path: Path) -> None:
    """A run logged in each format python-can writes and reads here holds every frame the
    nodes sent, and replays bit-exactly. SQLite's writer once lost the frames still queued
    for its thread at the end (86 of 587), and added a second run to the first's file."""
    import json

    from tests.cli_util import rda

    log, js = tmp_path / f"run{suffix}", tmp_path / "s.json"
    for _ in range(2):  # twice: the second run's log replaces the first's
        out = rda(
            "run", "--transport", "virtual", "--scenario", "fig9", "--duration", "1",
            "--quiet", "--log", str(log), "--summary-json", str(js),
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
    s = json.loads(js.read_text())
    sent = sum(s["gateway_sent"].values()) + sum(s["vehicle_sent"].values())
    assert s["frames"] == sent
    replayed = rda("replay", str(log))
    assert replayed.returncode == 0 and "bit-exact" in replayed.stdout, replayed.stdout


@pytest.mark.parametrize("suffix", [*log_formats(), ".log.gz"])
def test_a_threaded_run_closes_its_log_once_in_every_format(suffix: str, tmp_path: Path) -> None:
    """A run with a thread per node (here a gateway killed and restarted) logs through a
    ``can.Notifier``, which stops its listeners itself; the log's owner stopped the writer a
    second time, and python-can's BLF writer raised on that (a traceback after the run)."""
    from tests.cli_util import rda

    log = tmp_path / f"run{suffix}"
    out = rda(
        "run", "--transport", "virtual", "--scenario", "fig2", "--duration", "1", "--quiet",
        "--inject", "gateway-kill@0.5-0.7", "--log", str(log),
    )  # fmt: skip
    assert out.returncode == 0 and "Traceback" not in out.stderr, out.stderr
    replayed = rda("replay", str(log))
    assert replayed.returncode == 0 and "bit-exact" in replayed.stdout, replayed.stdout


def _damaged(src: Path, how: str) -> bytes:
    data = src.read_bytes()
    if how == "empty":
        return b""
    if how == "half":
        return data[: len(data) // 2]
    flipped = bytearray(data)  # 20 bytes of the last three quarters, XORed
    for i in range(20):
        flipped[len(data) // 4 + (i * 7919) % (3 * len(data) // 4)] ^= 0x5A
    return bytes(flipped)


@pytest.mark.parametrize("suffix", [".blf", ".db", ".log.gz"])
def test_a_damaged_binary_log_is_one_line_naming_its_format(suffix: str, tmp_path: Path) -> None:
    """python-can's readers raise their own errors on a damaged file (``struct.error``,
    ``zlib.error``, ``BLFParseError``, ``sqlite3.DatabaseError``, ``EOFError``): those were
    tracebacks, and one such log among several stopped the replay of all of them."""
    from tests.cli_util import assert_usage_error, rda

    src = tmp_path / f"src{suffix}"
    out = rda("run", "--transport", "virtual", "--scenario", "fig2", "--duration", "1",
              "--quiet", "--log", str(src))  # fmt: skip
    assert out.returncode == 0, out.stderr
    unreadable = []
    for how in ("empty", "half", "flipped"):
        bad = tmp_path / f"{how}{suffix}"
        bad.write_bytes(_damaged(src, how))
        replay, report = rda("replay", str(bad)), rda("report", str(bad))
        for result in (replay, report):
            assert "Traceback" not in result.stderr, result.stderr
            assert result.returncode in (0, 2), result.stderr  # a half BLF may still be read
        if replay.returncode == 2:
            assert_usage_error(replay, bad.name)
            unreadable.append(bad)
    assert tmp_path / f"empty{suffix}" in unreadable
    several = rda("replay", str(src), *map(str, unreadable))
    assert several.returncode == 2 and "Traceback" not in several.stderr, several.stderr
    assert f"src{suffix}: lock step" in several.stdout and "bit-exact" in several.stdout
    assert several.stdout.count("NOT REPLAYED") == len(unreadable)


def test_a_folder_given_as_the_log_is_named_a_folder(tmp_path: Path) -> None:
    from tests.cli_util import assert_usage_error, rda

    for command in ("replay", "report"):
        assert_usage_error(rda(command, str(tmp_path)), "is a directory; expected a CAN log file")


def test_lines_a_trc_reader_skips_are_one_warning_and_the_rest_replays(tmp_path: Path) -> None:
    """python-can's TRC reader skips a line it cannot parse and logs a warning of its own,
    which reached stderr as a stray line per skipped line. Now the log is read all the same,
    and one warning of ours says how many lines were skipped."""
    import warnings

    from rda.logs import SkippedLinesWarning, read_log
    from tests.cli_util import rda

    log = tmp_path / "run.trc"
    out = rda("run", "--transport", "virtual", "--scenario", "fig2", "--duration", "1",
              "--quiet", "--log", str(log))  # fmt: skip
    assert out.returncode == 0, out.stderr
    whole = read_log(log)
    lines = log.read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.trc"
    cut.write_text("".join([*lines, "   77 x\n", "   78 y\n"]))  # two lines python-can skips
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert len(read_log(cut)) == len(whole)
    said = [str(w.message) for w in caught if w.category is SkippedLinesWarning]
    assert len(said) == 1 and "2 lines python-can could not parse were skipped" in said[0]
    replayed = rda("replay", str(cut))
    assert replayed.returncode == 0 and "bit-exact" in replayed.stdout, replayed.stdout
    skipped = [ln for ln in replayed.stderr.splitlines() if "skipped" in ln]
    assert len(skipped) == 1 and "TRCReader" not in replayed.stderr.replace(skipped[0], "")
