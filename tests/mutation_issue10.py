"""Mutation check of the issue-10 code (opendbc's ``safety/tests/mutation.py`` habit, as
tests/mutation_issue9.py): the batch simulator, the Monte-Carlo campaign and its report, the
lost-worker path, the open-loop replay of wall-clock logs, the logs module and the bench's
percentile. Apply one deliberate bug at a time, run the tests that must see it, and expect
them to fail.

    RDA_COMPILED=0 .venv/bin/python tests/mutation_issue10.py

Not collected by pytest (it runs pytest itself, once per mutant, on the sources:
``RDA_COMPILED=0``). Exit status 1 if any mutant survives, or if a mutant's original text is
gone from its file.
"""

from __future__ import annotations

from mutation_run import run_mutants  # run as a script: tests/ is on sys.path

BATCH = "tests/test_batch.py"
CAMPAIGN = "tests/test_campaign.py::"
SAMPLING = (
    f"{CAMPAIGN}test_sampling_covers_the_corners_and_the_ranges "
    f"{CAMPAIGN}test_the_seed_drives_every_sampled_setting"
)
CHUNKS = (
    f"{CAMPAIGN}test_each_chunk_is_reduced_once_and_the_progress_counts_vehicles "
    f"{CAMPAIGN}test_no_more_worker_processes_than_tasks"
)
REPORT = " ".join(
    CAMPAIGN + t
    for t in (
        "test_clopper_pearson_against_reference_values",
        "test_the_worst_case_is_the_largest_excursion_among_the_vehicles_run",
        "test_departures_are_counted_with_their_bound",
        "test_a_pair_stopped_early_is_neither_complete_nor_safe",
        "test_the_distributions_are_the_percentiles_of_the_vehicles_run",
        "test_every_vehicles_replay_command_gives_back_its_case",
        "test_the_report_says_what_it_did_not_cover_exactly",
        "test_worst_case_replays_with_rda_simulate",
    )
)
OPEN_LOOP = " ".join(
    "tests/test_open_loop.py::" + t
    for t in (
        "test_a_regular_wall_clock_log_replays_identically",
        "test_the_cars_phase_does_not_change_the_replay",
        "test_the_history_ends_where_the_recorded_gateway_was_switched_off",
        "test_a_late_cycle_breaks_the_history_only_from_there",
        "test_an_input_just_before_a_logged_correction_is_uncertain",
        "test_a_late_first_cycle_does_not_shift_the_grid",
        "test_a_skipped_live_cycle_ends_the_history",
    )
)
LOGS = "tests/test_logs.py"
PERCENTILE = (
    "tests/test_bench.py::test_percentile_is_numpys_linear_percentile "
    "tests/test_bench.py::test_percentile_interpolates_between_ranks"
)

#: (file, original text, mutated text, the tests that must catch it: pytest arguments,
#: space-separated); the first occurrence is mutated
MUTANTS: list[tuple[str, str, str, str]] = [
    # --- rda/batch.py: the vectorised closed loop and its reductions
    (
        "rda/batch.py",
        "self.need = 1 + DEFAULT_SM_CONFIG.min_ok_state_init",
        "self.need = DEFAULT_SM_CONFIG.min_ok_state_init",
        BATCH,
    ),
    (
        "rda/batch.py",
        "static = np.where(self._camera_out, implausible, self._static[CameraLane])",
        "static = self._static[CameraLane]",
        BATCH,
    ),
    (
        "rda/batch.py",
        "first_bad[~np.isnan(unsafe_at)] = 0",
        "pass",
        BATCH,
    ),
    ("rda/batch.py", "acting += on.sum(axis=0)", "acting = on.sum(axis=0)", BATCH),
    (
        "rda/batch.py",
        "new_act = np.isnan(first_act) & on.any(axis=0)",
        "new_act = on.any(axis=0)",
        BATCH,
    ),
    ("rda/batch.py", "dc = blk_dc[K - 1].copy()", "dc = blk_dc[K - 2].copy()", BATCH),
    (
        "rda/batch.py",
        '"departed": (cars.max_abs_y_cg_m > road_border_m)',
        '"departed": (cars.max_abs_y_cg_m > y_L_m)',
        BATCH,
    ),
    # --- rda/campaign.py: sampling, chunks, their reduction, Ctrl-C, a lost worker
    ("rda/campaign.py", "for i in range(min(n, 16)):", "for i in range(min(n, 15)):", SAMPLING),
    ("rda/campaign.py", "        for j in range(4):", "        for j in range(3):", SAMPLING),
    (
        "rda/campaign.py",
        "levels = round((hi_lat - lo_lat) / LATENCY_STEP_S) + 1",
        "levels = round((hi_lat - lo_lat) / LATENCY_STEP_S)",
        SAMPLING,
    ),
    (
        "rda/campaign.py",
        "np.random.default_rng([seed, 1])",
        "np.random.default_rng([0, 1])",
        SAMPLING,
    ),
    (
        "rda/campaign.py",
        "latin_hypercube(n, len(names), np.random.default_rng(seed))",
        "latin_hypercube(n, len(names), np.random.default_rng(0))",
        SAMPLING,
    ),
    (
        "rda/campaign.py",
        "out[:, j] = (rng.permutation(n) + rng.random(n)) / n",
        "out[:, j] = rng.random(n)",
        CAMPAIGN + "test_latin_hypercube_has_one_point_per_stratum",
    ),
    (
        "rda/campaign.py",
        "pending = {pool.submit(run_chunk, t) for t in tasks}",
        "pending = {pool.submit(run_chunk, t) for t in tasks[1:]}",
        CAMPAIGN + "test_no_more_worker_processes_than_tasks",
    ),
    (
        "rda/campaign.py",
        "            _reduce(result, chunk_result)\n",
        "            _reduce(result, chunk_result)\n            _reduce(result, chunk_result)\n",
        CHUNKS,
    ),
    (
        "rda/campaign.py",
        "done += len(next(iter(chunk_result.metrics.values())))",
        "done += 1",
        CHUNKS,
    ),
    (
        "rda/campaign.py",
        'result.stop_signal = getattr(exc, "signum", int(signal.SIGINT))',
        "result.stop_signal = int(signal.SIGINT)",
        CAMPAIGN + "test_ctrl_c_or_sigterm_reports_what_was_done_and_ends_the_workers",
    ),
    (
        "rda/campaign.py",
        "except BrokenProcessPool as exc:",
        "except ZeroDivisionError as exc:",
        CAMPAIGN + "test_a_killed_worker_process_keeps_what_was_done",
    ),
    # --- rda/workers.py: a lost Dask cluster
    (
        "rda/workers.py",
        "return (CancelledError, OSError, TimeoutError)",
        "return (CancelledError, TimeoutError)",
        f"{CAMPAIGN}test_a_dask_connection_closed_while_a_chunk_is_awaited_is_a_lost_worker "
        f"{CAMPAIGN}test_a_lost_dask_cluster_keeps_what_was_done",
    ),
    # --- rda/campaign_report.py: the bound, the worst case and its replay, the report
    (
        "rda/campaign_report.py",
        "float(betaincinv(k + 1, n - k, confidence))",
        "float(betaincinv(k + 1, n - k, 1 - confidence))",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        "    if n == 0:\n        return 1.0",
        "    if n == 0:\n        return 0.0",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        'departed = m["departed"][done] > 0.5',
        'departed = m["departed"][done] > 1.5',
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        "i = int(idx[np.argmax(m[WORST_METRIC][done])])",
        "i = int(idx[np.argmin(m[WORST_METRIC][done])])",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        "i = int(idx[np.argmax(m[WORST_METRIC][done])])",
        "i = int(np.argmax(m[WORST_METRIC][done]))",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        'entry["worst"][WORST_METRIC] > worst[WORST_METRIC]',
        'entry["worst"][WORST_METRIC] < worst[WORST_METRIC]',
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        "if case.driver_gain != 1.0:",
        "if case.driver_gain > 1.0:",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        "float(np.percentile(v, q)) for q in PERCENTILES",
        "float(np.percentile(v, min(q, 99.0))) for q in PERCENTILES",
        REPORT,
    ),
    (
        "rda/campaign_report.py",
        '"complete": all(bool(d.all()) for d in res.done.values())',
        '"complete": all(bool(d.any()) for d in res.done.values())',
        REPORT,
    ),
    # --- rda/open_loop.py: the grid, the pairing, the history in step
    (
        "rda/open_loop.py",
        "node.on_frame(msg, t_k)",
        "node.on_frame(msg, msg.timestamp)",
        OPEN_LOOP,
    ),
    (
        "rda/open_loop.py",
        "return first + residuals[len(residuals) // 2]",
        "return first",
        OPEN_LOOP,
    ),
    (
        "rda/open_loop.py",
        "late_cycles = max(1, round(codec.delay_time_s(GatewayStatus) / period)) - 1",
        "late_cycles = max(1, round(codec.delay_time_s(GatewayStatus) / period))",
        OPEN_LOOP,
    ),
    (
        "rda/open_loop.py",
        "k = math.floor((m.timestamp - t0) / period + _EARLY_FRACTION)",
        "k = math.floor((m.timestamp - t0) / period)",
        OPEN_LOOP,
    ),
    (
        "rda/open_loop.py",
        "in_history and same and k == previous_k + 1 and k < off_k",
        "in_history and same and k < off_k",
        OPEN_LOOP,
    ),
    (
        "rda/open_loop.py",
        "result.merged = sorted(others + sent, key=lambda f: f[0])",
        "result.merged = sorted(others, key=lambda f: f[0])",
        "tests/test_open_loop.py::test_a_wall_clock_run_replays_in_step_with_its_recording",
    ),
    # --- rda/replay_jobs.py: a log as a job, and the logs a lost worker leaves
    (
        "rda/replay_jobs.py",
        'suffix = "".join(path.suffixes[-2:]) if path.suffix == ".gz" else path.suffix',
        "suffix = path.suffix",
        "tests/test_open_loop.py::test_a_gzipped_log_replays_as_the_plain_one",
    ),
    (
        "rda/replay_jobs.py",
        "raise LogError(str(exc).replace(tmp, job.name)) from None",
        "raise LogError(str(exc)) from None",
        "tests/test_open_loop.py::"
        "test_an_unreadable_log_among_several_is_named_and_the_others_replay",
    ),
    (
        "rda/replay_jobs.py",
        "if why is None or fut.done():",
        "if why is None:",
        "tests/test_open_loop.py::test_a_lost_dask_cluster_keeps_the_logs_done "
        "tests/test_open_loop.py::"
        "test_a_log_done_before_the_loss_keeps_its_result_whatever_its_place",
    ),
    (
        "rda/replay_jobs.py",
        "return _collect(jobs, futures, BrokenProcessPool, lost_locally, progress)",
        "return _collect(jobs, futures, OSError, lost_locally, progress)",
        "tests/test_open_loop.py::"
        "test_a_killed_local_worker_keeps_the_logs_done_and_names_those_lost",
    ),
    # --- rda/logs.py: a log's trace and stats
    (
        "rda/logs.py",
        "stats.modes[-1][1:] != (f.mode.name, f.reason.name)",
        "stats.modes[-1][1] != f.mode.name",
        LOGS,
    ),
    (
        "rda/logs.py",
        "at = (pairing.cycle or 0) * dt_s if pairing.synced else msg.timestamp - t0",
        "at = msg.timestamp - t0",
        LOGS,
    ),
    ("rda/logs.py", "if last_mode_off and rows:", "if False:", LOGS),
    (
        "rda/logs.py",
        "t0 = frames[0].timestamp if frames else 0.0",
        "t0 = 0.0",
        LOGS,
    ),
    (
        "rda/logs.py",
        "msg.timestamp < frames[i - 1].timestamp - by_s",
        "msg.timestamp < frames[i - 1].timestamp",
        LOGS,
    ),
    (
        "rda/logs.py",
        "back = back or decoded.frame.cycle < last_cycle",
        "back = back or decoded.frame.cycle <= last_cycle",
        LOGS,
    ),
    # --- rda/bench.py: the percentiles of its figures
    ("rda/bench.py", "hi = min(lo + 1, len(ordered) - 1)", "hi = lo", PERCENTILE),
    ("rda/bench.py", "ordered = sorted(values)", "ordered = list(values)", PERCENTILE),
]


#: mutants tried and left out, as no user could see them:
#:
#: * rda/batch.py ``cars.advance(np.where(active, out, RELEASE_RAD))`` -> ``cars.advance(out)``:
#:   the mode machine's ``active`` is ``to_active | (out != 0.0)``, so where it is False the
#:   output is already zero (RELEASE_RAD).
#: * rda/campaign_report.py, replay_command's ``or name in ("camera_latency_s", ...)`` dropped:
#:   a value left out is the default ``rda simulate`` takes anyway.


def main() -> int:
    return run_mutants(MUTANTS)


if __name__ == "__main__":
    raise SystemExit(main())
