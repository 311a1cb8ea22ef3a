"""``rda campaign``: the Monte-Carlo robustness campaign over Table 1 and the sensor chain.

Every (scenario, method) runs the same ``n`` sampled vehicles (:func:`sample_cases`):

* the true plant ``m, Iz, Cf, Cr, u`` over Table 1's ranges
  (:data:`vehicle_model.params.TABLE1_RANGES`), a Latin hypercube of ``n`` points whose first
  16 vehicles are moved to the 16 corners of the ``(m, Iz, Cf, Cr)`` box (their speed and
  the rest of their row stay as sampled);
* the camera latency, uniform over whole gateway periods in :data:`CAMPAIGN_RANGES`
  (0..100 ms: the range the design is certified for, ``rda design --latency-max``), and the
  camera noise over 0..0.05 m (one sigma; lane cameras are quoted at a few cm), each vehicle
  with its own noise seed;
* the driver's amplitude (x0.8..1.2) and timing (x0.9..1.1) of the scenario's steering
  (:class:`vehicle_sim.driver.ScaledDriver`).

The vehicles run in chunks (:func:`run_chunk`, one :func:`rda.batch.simulate_batch` call) on
every local core (:mod:`concurrent.futures`) or, with ``scheduler``, as tasks on a Dask
distributed cluster: the same chunks and the same function, results reduced as they arrive
into arrays indexed by vehicle, so the order of arrival changes nothing. Ctrl-C cancels
the chunks not started, waits for the running ones to end (their results are dropped), and
keeps every chunk already reduced; the report then covers those vehicles only. SIGTERM
does the same (a test bench's supervisor stopping the run), and so does a lost worker: the
Dask cluster gone, or a local worker process killed (:class:`rda_base.errors.WorkerLostError`,
reported after the partial report). The local workers end with the campaign however it ends
(:func:`rda.workers.die_with_parent`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from busnode.cli import stop_on_signals
from gateway.control_law import Method
from rda.batch import METRICS, simulate_batch
from rda.workers import connect, lost, lost_errors, lost_locally, start_worker
from rda_base.errors import UsageError, WorkerLostError
from vehicle_model.params import NOMINAL, TABLE1_RANGES, VehicleParams
from vehicle_sim.batch import VehicleCase
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.sensors import DEFAULT_CHAIN, SensorChain

FloatArray = NDArray[np.float64]

#: what the campaign varies besides Table 1, (low, high)
CAMPAIGN_RANGES: dict[str, tuple[float, float]] = {
    "camera_latency_s": (0.0, 0.1),  #: whole 10 ms periods, uniform over the 11 values
    "camera_noise_m": (0.0, 0.05),  #: one sigma
    "driver_gain": (0.8, 1.2),
    "driver_time_scale": (0.9, 1.1),
}
PLANT_NAMES = ("m", "Iz", "Cf", "Cr", "u")
#: the camera's settings the campaign samples per vehicle, unless ``--sensor`` fixes one
SAMPLED_CAMERA = ("camera_latency_s", "camera_noise_m", "camera_seed")
LATENCY_STEP_S = 0.01  #: the gateway period: the chain's times are whole periods


@dataclass(frozen=True)
class Task:
    """One chunk: vehicles ``start .. start + len(cases)`` of a (scenario, method)."""

    scenario: str
    method: str
    start: int
    cases: tuple[VehicleCase, ...]


@dataclass
class ChunkResult:
    scenario: str
    method: str
    start: int
    metrics: dict[str, FloatArray]
    vehicle_seconds: float


@dataclass
class CampaignResult:
    """Metrics per (scenario, method), one row per vehicle (NaN where not run)."""

    n: int
    seed: int
    scenarios: tuple[str, ...]
    methods: tuple[str, ...]
    base_chain: SensorChain
    cases: tuple[VehicleCase, ...]
    metrics: dict[tuple[str, str], dict[str, FloatArray]]
    done: dict[tuple[str, str], NDArray[np.bool_]]
    interrupted: bool = False
    #: the signal that stopped it (SIGINT for Ctrl-C, SIGTERM), when ``interrupted``
    stop_signal: int = 0
    #: why it stopped before its end when a worker was lost (:class:`WorkerLostError`)
    lost: str | None = None
    wall_s: float = 0.0
    vehicle_seconds: float = 0.0
    workers: str = ""
    extra: dict[str, Any] = field(default_factory=dict)
    #: the camera settings every vehicle took from ``base_chain`` (not sampled)
    fixed: tuple[str, ...] = ()


def sample_cases(
    n: int, seed: int, base: SensorChain = DEFAULT_CHAIN, fixed: Collection[str] = ()
) -> list[VehicleCase]:
    """``n`` vehicles: a Latin hypercube over Table 1, the camera and the driver, the first
    ``min(n, 16)`` of them on the corners of Table 1's ``(m, Iz, Cf, Cr)`` box.

    The camera settings of :data:`SAMPLED_CAMERA` named in ``fixed`` keep ``base``'s value in
    every vehicle. The hypercube is the same either way, so the plants and the driver of a
    seed do not change when a camera setting is fixed.
    """
    names = [*PLANT_NAMES, *CAMPAIGN_RANGES]
    unit = latin_hypercube(n, len(names), np.random.default_rng(seed))
    for i in range(min(n, 16)):  # corner i: bit j of i picks the low/high end of name j
        for j in range(4):
            unit[i, j] = float((i >> j) & 1)
    seeds = np.random.default_rng([seed, 1]).integers(0, 2**32 - 1, size=n)
    lo_lat, hi_lat = CAMPAIGN_RANGES["camera_latency_s"]
    levels = round((hi_lat - lo_lat) / LATENCY_STEP_S) + 1
    chain0 = dataclasses.asdict(base)
    params0 = dataclasses.asdict(NOMINAL)
    cases = []
    for i in range(n):
        row = dict(zip(names, unit[i].tolist(), strict=True))
        plant = {k: _scale(row[k], *TABLE1_RANGES[k]) for k in PLANT_NAMES}
        level = min(int(row["camera_latency_s"] * levels), levels - 1)
        sampled = {
            "camera_latency_s": round(lo_lat + level * LATENCY_STEP_S, 6),
            "camera_noise_m": _scale(row["camera_noise_m"], *CAMPAIGN_RANGES["camera_noise_m"]),
            "camera_seed": int(seeds[i]),
        }
        chain = {k: v for k, v in sampled.items() if k not in fixed}
        cases.append(
            VehicleCase(  # built directly: 10 000 validated with_overrides() cost 0.5 s
                VehicleParams(**{**params0, **plant}),
                SensorChain(**{**chain0, **chain}),
                _scale(row["driver_gain"], *CAMPAIGN_RANGES["driver_gain"]),
                _scale(row["driver_time_scale"], *CAMPAIGN_RANGES["driver_time_scale"]),
            )
        )
    return cases


def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> FloatArray:
    """``n`` points in ``[0, 1)^d``, one in each of the ``n`` strata of every axis (McKay's
    Latin hypercube, what ``scipy.stats.qmc.LatinHypercube`` draws; importing scipy.stats
    would cost 0.6 s of the 10 s this campaign has for 10 000 vehicles)."""
    out = np.empty((n, d))
    for j in range(d):
        out[:, j] = (rng.permutation(n) + rng.random(n)) / n
    return out


def _scale(x: float, lo: float, hi: float) -> float:
    return float(lo + x * (hi - lo))


def run_chunk(task: Task) -> ChunkResult:
    """Simulate one chunk (the unit of work, locally and on Dask)."""
    scenario = get_scenario(task.scenario)
    res = simulate_batch(scenario, task.cases, task.method)
    return ChunkResult(
        task.scenario,
        task.method,
        task.start,
        res.metrics,
        len(task.cases) * scenario.duration_s,
    )


def make_tasks(
    cases: Sequence[VehicleCase], scenarios: Sequence[str], methods: Sequence[str], chunk: int
) -> list[Task]:
    return [
        Task(s, m, i, tuple(cases[i : i + chunk]))
        for s in scenarios
        for m in methods
        for i in range(0, len(cases), chunk)
    ]


def check_names(scenarios: Sequence[str], methods: Sequence[str]) -> None:
    """A ScenarioError / UsageError for an unknown name (before any work starts)."""
    for s in scenarios:
        get_scenario(s)
    known = [m.value for m in Method]
    for m in methods:
        if m not in known:
            raise UsageError(f"unknown method {m!r}; expected one of: {', '.join(known)}")
    if not scenarios or not methods:
        raise UsageError("expected at least one scenario and one method")
    for option, names in (("--scenario", scenarios), ("--method", methods)):
        twice = sorted({name for name in names if list(names).count(name) > 1})
        if twice:
            raise UsageError(f"{option}: expected each name once, got {', '.join(twice)} twice")


def run_campaign(
    n: int,
    scenarios: Sequence[str],
    methods: Sequence[str],
    seed: int = 0,
    base_chain: SensorChain = DEFAULT_CHAIN,
    workers: int | None = None,
    scheduler: str | None = None,
    chunk: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    fixed: Collection[str] = (),
) -> CampaignResult:
    """Run the campaign; ``progress(vehicles_done, vehicles_total)`` after each chunk.
    ``fixed``: the camera settings (:data:`SAMPLED_CAMERA`) every vehicle takes from
    ``base_chain`` instead of sampling them.

    Raises
    ------
    UsageError
        ``n`` or ``workers`` below 1, a negative ``seed``, or an unknown scenario or method.
    TransportError
        The Dask scheduler cannot be reached (:func:`rda.workers.connect`).

    A worker lost while it runs (:class:`WorkerLostError`) does not raise: the result keeps
    what was done, with the reason in ``lost``.
    """
    if n < 1:
        raise UsageError(f"--n must be >= 1, got {n}")
    if n > MAX_VEHICLES:  # every vehicle's case and metrics are held in this process
        raise UsageError(f"--n must be <= {MAX_VEHICLES}, got {n}")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be >= 1, got {workers}")
    if seed < 0:
        raise UsageError(f"--seed must be >= 0, got {seed}")
    check_names(scenarios, methods)
    _check_chain(base_chain)
    if chunk is not None and chunk < 1:
        raise UsageError(f"--chunk must be >= 1, got {chunk}")
    wall0 = time.perf_counter()
    unknown = sorted(set(fixed) - set(SAMPLED_CAMERA))
    if unknown:
        raise UsageError(f"expected fixed camera settings among {SAMPLED_CAMERA}, got {unknown}")
    cases = sample_cases(n, seed, base_chain, fixed)
    # The chunks depend on n alone, not on the workers or the executor: a batch's rounding
    # depends on its members (one expm scaling per stack), so equal chunks give equal bits.
    size = chunk or default_chunk(n)
    tasks = make_tasks(cases, scenarios, methods, size)
    # no more processes than tasks: each costs a fork and an interpreter's memory
    k = min(workers or os.cpu_count() or 1, len(tasks))
    keys = [(s, m) for s in scenarios for m in methods]
    result = CampaignResult(
        n, seed, tuple(scenarios), tuple(methods), base_chain, tuple(cases),
        {key: {name: np.full(n, np.nan) for name in METRICS} for key in keys},
        {key: np.zeros(n, dtype=bool) for key in keys}, fixed=tuple(sorted(fixed)),
    )  # fmt: skip
    total = n * len(keys)
    done = 0
    if scheduler is not None:  # also "": Dask's error, not a silent local run
        runner, result.workers = _dask_results(tasks, scheduler), f"dask {scheduler}"
    else:
        runner, result.workers = _local_results(tasks, k), f"{k} local processes"
    try:
        for chunk_result in runner:
            _reduce(result, chunk_result)
            done += len(next(iter(chunk_result.metrics.values())))
            if progress is not None:
                progress(done, total)
    except KeyboardInterrupt as exc:  # Ctrl-C, or SIGTERM (Interrupted)
        result.interrupted = True
        result.stop_signal = getattr(exc, "signum", int(signal.SIGINT))
    except WorkerLostError as exc:
        result.lost = str(exc)
    finally:  # also on any other error: the pool shut down, Ctrl-C's handler put back
        _close(runner)
    result.wall_s = time.perf_counter() - wall0
    return result


#: the most vehicles of one campaign: their cases and metrics are held in the caller's
#: process (~2 kB a vehicle with four pairs)
MAX_VEHICLES = 10_000_000


#: the most vehicles per task by default: a batch's per-period cost is mostly numpy's call
#: overhead below a few thousand vehicles (fig10 / proposed, one core, ns per vehicle and
#: period: 1150 at 500, 960-1010 at 1000, 740-780 at 2500, 660 at 5000)
MAX_DEFAULT_CHUNK = 2500


def default_chunk(n: int) -> int:
    """Vehicles per task: a quarter of ``n`` (so two cores share the work and Ctrl-C keeps
    some), 16..:data:`MAX_DEFAULT_CHUNK`."""
    return max(16, min(MAX_DEFAULT_CHUNK, math.ceil(n / 4)))


def _check_chain(chain: SensorChain) -> None:
    """The chain's fixed times must be whole gateway periods (a ConfigError, up front)."""
    from gateway.controller import load_bank
    from vehicle_sim.sensors import periods

    dt = load_bank().dt_s
    periods(chain.camera_period_s, dt, "camera_rate_hz (its period)")
    periods(chain.actuator_latency_s, dt, "actuator_latency_s")


def _close(runner: Iterator[ChunkResult]) -> None:
    """Stop a runner (after Ctrl-C, an error, or its end: then it does nothing), keeping the
    chunks that were already reduced."""
    close = getattr(runner, "close", None)
    if close is not None:
        with contextlib.suppress(KeyboardInterrupt):  # a second Ctrl-C while chunks finish
            close()


def _reduce(result: CampaignResult, r: ChunkResult) -> None:
    key = (r.scenario, r.method)
    rows = slice(r.start, r.start + len(r.metrics["departed"]))
    for name, values in r.metrics.items():
        result.metrics[key][name][rows] = values
    result.done[key][rows] = True
    result.vehicle_seconds += r.vehicle_seconds


class Interrupted(KeyboardInterrupt):
    """The campaign was stopped by ``signum`` (SIGTERM; Ctrl-C is a plain KeyboardInterrupt)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def _sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises :class:`Interrupted` where it lands, as Ctrl-C raises KeyboardInterrupt
    (for the loops that run no pool: one process, or Dask). Only in the main thread."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise Interrupted(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: how often the local runner looks whether Ctrl-C was pressed while it waits for chunks [s]
INTERRUPT_POLL_S = 0.05


def _local_results(tasks: Iterable[Task], workers: int) -> Iterator[ChunkResult]:
    """Chunks on ``workers`` processes, yielded as they finish. Ctrl-C, or closing the
    generator, cancels what has not started and waits for the chunks that are running; the
    generator then raises KeyboardInterrupt (on Ctrl-C), as the one-process loop does.

    While the pool runs, Ctrl-C only sets an event (:func:`busnode.cli.stop_on_signals`): a
    KeyboardInterrupt may land anywhere in the main thread, also inside
    :func:`concurrent.futures.wait` while it takes its futures' locks one by one (CPython
    3.11's ``_AcquireFutures``, plain Python). The locks taken so far are then never
    released, the pool's thread blocks on the next of those futures to finish, and the
    pool's shutdown waits for ever. With the event, the runner raises it itself, outside the
    library.
    """
    tasks = list(tasks)
    if workers == 1 or len(tasks) == 1:
        with _sigterm_interrupts():
            for t in tasks:
                yield run_chunk(t)
        return
    interrupted, terminated = threading.Event(), threading.Event()
    # also a 2nd Ctrl-C during shutdown
    with stop_on_signals(interrupted, [signal.SIGINT]), stop_on_signals(
        terminated, [signal.SIGTERM]
    ):
        pool = ProcessPoolExecutor(
            max_workers=workers, initializer=start_worker, initargs=(os.getpid(),)
        )
        try:
            pending = {pool.submit(run_chunk, t) for t in tasks}
            while pending and not (interrupted.is_set() or terminated.is_set()):
                finished, pending = wait(
                    pending, timeout=INTERRUPT_POLL_S, return_when=FIRST_COMPLETED
                )
                for f in finished:
                    try:
                        chunk = f.result()
                    except BrokenProcessPool as exc:
                        raise lost_locally(exc) from None
                    yield chunk
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    if terminated.is_set():
        raise Interrupted(signal.SIGTERM)
    if interrupted.is_set():
        raise KeyboardInterrupt


def _dask_results(tasks: Iterable[Task], address: str) -> Iterator[ChunkResult]:
    """The same chunks as tasks on a Dask distributed cluster, yielded as they arrive. A
    cluster that goes away raises :class:`WorkerLostError`; a chunk's own error is raised
    as it is."""
    client = connect(address)
    from distributed import as_completed

    try:
        futures = client.map(run_chunk, list(tasks), pure=False)
        try:
            with _sigterm_interrupts():
                for f in as_completed(futures):  # type: ignore[no-untyped-call]
                    try:
                        chunk = f.result()
                    except lost_errors() as exc:
                        raise lost(address, exc) from None
                    yield chunk
        finally:
            with contextlib.suppress(*lost_errors()):  # nothing to cancel on a lost cluster
                client.cancel(futures)  # type: ignore[no-untyped-call]
    finally:
        client.close()  # type: ignore[no-untyped-call]
