"""The files a command writes (``--log``, ``--csv``, ``--summary-json``, ``--plot``), checked
before it starts: a format the writer knows, in a place this process can write.

A run or a simulation that fails only when it writes its results wastes the run and ends in
a traceback; here a bad path is a :class:`rda_base.errors.UsageError` (one line, exit 2)
before anything starts.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from rda_base.errors import NO_ROOM_ERRNOS, OutputError, UsageError

__all__ = [
    "check_distinct", "check_output_file", "check_output_folder", "check_outputs",
    "log_formats", "plot_formats",
    "write_json", "writing",
]


def log_formats(gzipped: bool = False) -> list[str]:
    """The suffixes python-can both writes and reads back (a run reads its log); with
    ``gzipped``, those it can also write through gzip (its file-based writers)."""
    from can.io.generic import BinaryIOMessageWriter, TextIOMessageWriter
    from can.io.logger import MESSAGE_WRITERS
    from can.io.player import MESSAGE_READERS

    streams = (BinaryIOMessageWriter, TextIOMessageWriter)
    return sorted(
        suffix
        for suffix, writer in MESSAGE_WRITERS.items()
        if suffix in MESSAGE_READERS
        and (not gzipped or issubclass(writer, streams))
        and (suffix != ".mf4" or _mf4_available())
    )


def _mf4_available() -> bool:
    """Whether python-can's MF4 writer can run here: it needs the optional asammdf package
    (python-can's own module says so: ``can.io.mf4.asammdf`` is None without it)."""
    from can.io import mf4

    return getattr(mf4, "asammdf", None) is not None


def plot_formats() -> list[str]:
    """The suffixes matplotlib's ``savefig`` writes."""
    from matplotlib.backend_bases import FigureCanvasBase

    return sorted(f".{ext}" for ext in FigureCanvasBase.get_supported_filetypes())


def _format_of(path: Path, compressed: bool) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if compressed and len(suffixes) >= 2 and suffixes[-1] == ".gz":
        return suffixes[-2]
    return path.suffix.lower()


def check_output_file(
    option: str,
    path: Path | None,
    formats: Sequence[str] | None = None,
    *,
    compressed: bool = False,
) -> None:
    """Raise a :class:`UsageError` unless ``path`` (``None``: not asked for) ends in one of
    ``formats`` (any suffix if None; ``compressed``: optionally followed by ``.gz``) and can
    be written. Missing folders are made; the file itself is left as it was."""
    if path is None:
        return
    if formats is not None:
        fmt = _format_of(path, compressed)
        if fmt not in formats:
            gz = " (optionally .gz)" if compressed else ""
            raise UsageError(
                f"{option} {path}: expected a file ending in {', '.join(formats)}{gz}, "
                f"but got {fmt or 'no suffix'}"
            )
    from busnode.cli import check_writable_file

    check_writable_file(option, path, make_folders=True)


def check_output_folder(option: str, path: Path | None) -> None:
    """Raise a :class:`UsageError` unless files can be written in the folder ``path`` (None:
    not asked for); it is made if missing."""
    if path is None:
        return
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: expected a folder, but it is a file")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write in it: {exc.strerror or exc}") from exc


def check_outputs(
    *,
    log: Path | None = None,
    csv: Path | None = None,
    summary_json: Path | None = None,
    plot: Path | None = None,
    reads: Path | None = None,
) -> None:
    """A command's ``--log``, ``--csv``, ``--summary-json`` and ``--plot`` (those given):
    each one a file that can be written, no two the same file, and none the file the
    command ``reads`` (``rda report``'s log: ``--csv LOG`` replaced it with the CSV)."""
    check_distinct(
        [("--log", log), ("--csv", csv), ("--summary-json", summary_json), ("--plot", plot)],
        reads,
    )
    if log is not None:
        gzipped = log.suffix.lower() == ".gz"
        if _format_of(log, compressed=True) == ".mf4" and not _mf4_available():
            raise UsageError(
                f"--log {log}: python-can writes MF4 only with the asammdf package (pip "
                "install 'python-can[mf4]'); expected it installed, or another format"
            )
        check_output_file("--log", log, log_formats(gzipped), compressed=True)
    check_output_file("--csv", csv)
    check_output_file("--summary-json", summary_json)
    check_output_file("--plot", plot, plot_formats() if plot else None)


def check_distinct(outputs: list[tuple[str, Path | None]], reads: Path | None = None) -> None:
    """UsageError if two of ``outputs`` (option, path) are one file, or one is ``reads``:
    one would replace the other's work (``rda design --export X --bank X``)."""
    seen: dict[Path, str] = {}
    if reads is not None:
        seen[reads.resolve()] = "the log it reads"
    for option, path in outputs:
        if path is None:
            continue
        where = path.resolve()
        if where in seen:
            raise UsageError(
                f"{option} {path} is also {seen[where]}; expected a file of its own"
            )
        seen[where] = option


@contextlib.contextmanager
def writing(option: str, path: Path) -> Iterator[None]:
    """Around the writing of ``option``'s ``path``: what the machine will not store (a full
    disk, a read-only or failing file system) becomes an :class:`OutputError` that names it.
    Any other ``OSError`` keeps its traceback."""
    try:
        yield
    except OSError as exc:
        if exc.errno not in NO_ROOM_ERRNOS:
            raise
        raise OutputError(f"{option} {path}: cannot write it: {exc.strerror}") from exc


def write_json(option: str, path: Path, value: object) -> None:
    """Write ``value`` as indented JSON to ``path``, the file of ``option`` (:func:`writing`)."""
    import json

    with writing(option, path):
        path.write_text(json.dumps(value, indent=1) + "\n")
