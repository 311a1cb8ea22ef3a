"""Replaying many logs at once: on local cores (``ProcessPoolExecutor``) or on a Dask cluster
(the ``distributed`` package, the ``scale`` extra), and the files ``rda replay --out`` writes.

A task is one :class:`LogJob` and :func:`replay_job`: it carries the log's bytes, not its
path, so a worker needs no shared file system, and returns plain data
(:class:`rda.open_loop.OpenLoopResult`). Every worker runs the same function, so local and
Dask results are equal (tested on a ``LocalCluster`` on 127.0.0.1).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from dbc.codec import Codec, SimSync
from rda.open_loop import OpenLoopResult, ReplayOptions, compare, open_loop, to_message
from rda_base.errors import LogError

__all__ = ["LogJob", "replay_job", "replay_many", "write_outputs"]


@dataclass(frozen=True)
class LogJob:
    """One log to replay, as data: its name, file suffix and bytes (a worker needs no
    shared file system)."""

    name: str
    suffix: str
    content: bytes

    @classmethod
    def from_path(cls, path: Path) -> LogJob:
        if path.is_dir():
            raise LogError(f"log file {path} is a directory; expected a CAN log file")
        if not path.is_file():
            raise LogError(f"log file {path} does not exist")
        # a gzipped log keeps its format's suffix too (.log.gz): python-can reads by both
        suffix = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix
        return cls(str(path), suffix, path.read_bytes())


def _read_job(job: LogJob) -> list[can.Message]:
    from rda.logs import read_log

    fd, tmp = tempfile.mkstemp(suffix=job.suffix or ".log")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(job.content)
        try:
            return read_log(tmp)
        except LogError as exc:
            raise LogError(str(exc).replace(tmp, job.name)) from None
    finally:
        os.unlink(tmp)


def replay_job(job: LogJob, options: ReplayOptions, with_compare: bool) -> OpenLoopResult:
    """Replay one log, whatever its clock: a wall-clock log open loop (and compared with
    its corrections if ``with_compare``), a lock-step log bit-exactly (:mod:`rda.replay`).
    The task a local process or a Dask worker runs. A log that cannot be read or replayed
    (a LogError: not a CAN log, no frames, another SecOC key) is a result of kind "error"
    with the reason in ``notes``, so that the other logs of a run still replay."""
    try:
        return _replay_job(job, options, with_compare)
    except LogError as exc:
        return OpenLoopResult(name=job.name, kind="error", notes=[str(exc)])


def _replay_job(job: LogJob, options: ReplayOptions, with_compare: bool) -> OpenLoopResult:
    from dbc.codec import load_database

    codec = Codec(load_database(options.dbc)) if options.dbc else Codec.default()
    frames = _read_job(job)
    sync_id = codec.frame_id(SimSync)
    if any(m.arbitration_id == sync_id for m in frames):
        from gateway.control_law import Method
        from gateway.node import checked_bank
        from rda.replay import replay

        bank = checked_bank(codec, options.controller)
        exact = replay(frames, codec, bank, Method(options.method))
        return OpenLoopResult(
            name=job.name,
            kind="sync",
            bit_exact=exact.ok,
            compared_frames=exact.compared,
            mismatches=len(exact.mismatches),
            mode_cycles={"cycles": exact.cycles},
            notes=exact.notes(),
        )
    from dbc.secoc import Authenticator, load_key
    from gateway.inputs import INPUT_TYPES
    from rda.genuine import foreign_note, without_foreign_corrections

    foreign: list[int] = []
    input_ids = {codec.frame_id(t) for t in INPUT_TYPES}
    if any(m.arbitration_id in input_ids for m in frames):  # else open_loop says so, in a line
        # the logged corrections are the gateway's alone: its phase, and what --compare pairs
        frames, foreign = without_foreign_corrections(frames, codec, Authenticator(load_key()))
    result = open_loop(frames, codec, options, job.name)
    if foreign:
        result.notes.append(foreign_note(len(foreign), " of the grid's phase and of --compare"))
    if with_compare:
        result.comparison = compare(frames, result, codec)
    return result


def replay_many(
    jobs: Sequence[LogJob],
    options: ReplayOptions,
    *,
    with_compare: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[OpenLoopResult], None] | None = None,
) -> list[OpenLoopResult]:
    """Replay ``jobs`` in parallel; the results in the order of ``jobs``.

    ``scheduler``: a Dask scheduler address (``tcp://127.0.0.1:8786``) to run on; else local
    processes, ``workers`` of them (default: one per core, at most one per log; one log runs
    in this process).

    Raises
    ------
    UsageError
        ``scheduler`` is given but the ``distributed`` package is not installed, or it is
        not an address (:func:`rda.workers.connect`); TransportError: it cannot be reached.

    A worker that goes away while the logs replay (the Dask cluster lost, a local worker
    process killed) raises nothing: the logs done keep their results, and each log not done
    is a result of kind ``"lost"`` whose note says why.
    """
    if scheduler is not None:
        return _on_dask(jobs, options, with_compare, scheduler, progress)
    n = min(len(jobs), workers or os.cpu_count() or 1)
    if n <= 1:
        results = []
        for job in jobs:
            results.append(replay_job(job, options, with_compare))
            if progress:
                progress(results[-1])
        return results
    from rda.workers import die_with_parent, lost_locally

    with ProcessPoolExecutor(
        max_workers=n, initializer=die_with_parent, initargs=(os.getpid(),)
    ) as pool:
        futures = [pool.submit(replay_job, job, options, with_compare) for job in jobs]
        return _collect(jobs, futures, BrokenProcessPool, lost_locally, progress)


def _collect(
    jobs: Sequence[LogJob],
    futures: Sequence[Any],
    lost_errors: type[BaseException] | tuple[type[BaseException], ...],
    lost: Callable[[BaseException], BaseException],
    progress: Callable[[OpenLoopResult], None] | None,
) -> list[OpenLoopResult]:
    """The futures' results in order; from the first whose worker was lost (``lost_errors``,
    described by ``lost``), a ``"lost"`` result for every job not done."""
    out: list[OpenLoopResult] = []
    why: str | None = None
    for job, fut in zip(jobs, futures, strict=True):
        if why is None or fut.done():  # a task done before the loss keeps its result
            try:
                out.append(fut.result())
            except lost_errors as exc:
                why = why or str(lost(exc))
                out.append(OpenLoopResult(name=job.name, kind="lost", notes=[why]))
                continue
            if progress:
                progress(out[-1])
        else:
            out.append(OpenLoopResult(name=job.name, kind="lost", notes=[why]))
    return out


def _on_dask(
    jobs: Sequence[LogJob],
    options: ReplayOptions,
    with_compare: bool,
    scheduler: str,
    progress: Callable[[OpenLoopResult], None] | None,
) -> list[OpenLoopResult]:
    from rda.workers import connect, lost, lost_errors

    client = connect(scheduler)
    try:
        futures = [
            client.submit(replay_job, job, options, with_compare, pure=False) for job in jobs
        ]
        return _collect(
            jobs, futures, lost_errors(), lambda exc: lost(scheduler, exc), progress
        )
    finally:
        client.close()  # type: ignore[no-untyped-call]


def write_outputs(result: OpenLoopResult, out_dir: Path, codec: Codec) -> tuple[Path, Path]:
    """``OUT/STEM.replay.log`` (the log, the gateway's frames replaced by the replayed ones)
    and ``OUT/STEM.replay.csv`` (what ``rda report`` makes of it)."""
    from rda.logs import decode_log

    stem = Path(result.name).stem
    log_path = out_dir / f"{stem}.replay.log"
    csv_path = out_dir / f"{stem}.replay.csv"
    messages = [to_message(f) for f in result.merged]
    writer = can.Logger(str(log_path), channel="replay")
    try:
        for msg in messages:
            writer.on_message_received(msg)
    finally:
        writer.stop()
    trace, _ = decode_log(messages, codec)
    trace.write_csv(csv_path)
    return log_path, csv_path
