"""``rda bench``: every figure is there and consistent. Correctness only: tiny sizes, and no
figure is compared with a target (CI must not fail because the machine was slow)."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from rda.bench import KEYS, NullBus, measure_cycle, percentile
from rda_base.compiled import BUILD_DIR, ENV, ROOT, check_build
from tests.cli_util import assert_usage_error, rda

QUICK = ("bench", "--quick", "--cycles", "300")


@pytest.fixture(scope="module")
def figures() -> dict:
    out = rda(*QUICK, "--json", timeout=300)
    assert out.returncode == 0, out.stderr
    assert "rda bench:" in out.stderr  # progress goes to stderr, not into the JSON
    return json.loads(out.stdout)


def test_the_json_has_every_key(figures: dict) -> None:
    assert set(KEYS) <= set(figures)
    for key in KEYS:
        if key == "cycles_in_60_s":
            assert figures[key] is None  # the quick run is not 60 s long
        else:
            assert isinstance(figures[key], float) and figures[key] > 0, key


def test_the_forked_start_up_is_measured(figures: dict) -> None:
    also = figures["also"]
    assert isinstance(also["node_start_forked_s"], float) and also["node_start_forked_s"] > 0
    assert isinstance(also["zygote_preload_s"], float) and also["zygote_preload_s"] >= 0


def test_the_lock_step_ceiling_is_the_period_over_the_nodes_work(figures: dict) -> None:
    also = figures["also"]
    assert also["nodes_us_per_period"] > 0 and also["thread_round_trip_us"] > 0
    assert also["sync_inprocess_ceiling"] == pytest.approx(10_000.0 / also["nodes_us_per_period"])


def test_the_cycle_is_timed_by_piece_and_the_floor_by_its_decodes_and_encodes(
    figures: dict,
) -> None:
    pieces, floor = figures["also"]["cycle_pieces_us"], figures["also"]["codec_floor_pieces_us"]
    assert set(pieces) == {"decode", "latch", "ecu", "encode", "secoc"}
    assert set(floor) == {"decode", "encode"}
    for value in (*pieces.values(), *floor.values()):
        assert isinstance(value, float) and math.isfinite(value) and value > 0


def test_the_library_floor_is_measured_beside_the_codec_floor(figures: dict) -> None:
    also = figures["also"]
    assert isinstance(also["library_floor_us_p50"], float) and also["library_floor_us_p50"] > 0
    ratio = also["library_floor_over_codec_floor"]
    assert isinstance(ratio, float) and math.isfinite(ratio) and ratio > 0


def test_the_ratios_are_the_ratios_of_the_figures(figures: dict) -> None:
    assert figures["cycle_over_codec_floor"] == pytest.approx(
        figures["cycle_us_p50"] / figures["codec_floor_us_p50"]
    )
    assert figures["lateness_ratio_p99"] == pytest.approx(
        figures["lateness_us_p99"] / figures["bare_loop_lateness_us_p99"]
    )
    assert figures["cycle_us_p99"] >= figures["cycle_us_p50"]


def test_the_campaign_figures_are_consistent(figures: dict) -> None:
    also = figures["also"]
    assert also["campaign_vehicles"] == 64
    assert figures["campaign_vehicle_seconds_per_s"] == pytest.approx(
        64 * 15.0 / also["campaign_wall_s"]
    )
    assert figures["campaign_speedup_vs_python_control"] == pytest.approx(
        also["python_control_run_s"] / (also["campaign_wall_s"] / 64)
    )
    assert also["campaign_speedup_vs_python_control_100hz"] == pytest.approx(
        also["python_control_100hz_run_s"] / (also["campaign_wall_s"] / 64)
    )


def test_the_python_control_loop_is_the_closed_loop() -> None:
    """python-control's nlsys of the loop at 1 kHz against rda simulate (what the nlsys leaves
    out: the gateway's limits and mode machine, whose arming moves the correction ~1e-3)."""
    from rda.bench_campaign import python_control_run
    from rda.simulation import simulate
    from vehicle_sim.scenarios import get_scenario

    _, resp = python_control_run("fig10")
    assert resp.time[1] - resp.time[0] == pytest.approx(1e-3)  # the plant's rate
    s = simulate(get_scenario("fig10"), "proposed").summary
    assert np.max(np.abs(resp.outputs[1])) == pytest.approx(s["max_abs_y_cg_m"], rel=2e-4)
    assert np.max(np.abs(resp.outputs[2])) == pytest.approx(s["max_abs_correction_rad"], rel=2e-3)


def test_the_lighter_python_control_loop_is_the_loop_at_100_hz() -> None:
    """The conservative figure's loop: all at the gateway period, against rda simulate with the
    camera at 100 Hz (what it leaves out besides: the driver at 1 kHz, a 1e-3 effect)."""
    from rda.bench_campaign import python_control_run
    from rda.simulation import simulate
    from vehicle_sim.scenarios import get_scenario
    from vehicle_sim.sensors import DEFAULT_CHAIN

    chain = DEFAULT_CHAIN.with_overrides({"camera_rate_hz": 100.0})
    _, resp = python_control_run("fig10", None, chain)
    assert resp.time[1] - resp.time[0] == pytest.approx(0.01)
    s = simulate(get_scenario("fig10"), "proposed", sensors=chain).summary
    assert np.max(np.abs(resp.outputs[1])) == pytest.approx(s["max_abs_y_cg_m"], rel=2e-3)
    assert np.max(np.abs(resp.outputs[2])) == pytest.approx(s["max_abs_correction_rad"], rel=2e-3)


def test_the_wall_clock_loop_ran_the_law(figures: dict) -> None:
    m = figures["measured"]
    assert m["cycles"] == 300 and m["cycles_expected"] == 100
    assert 0 < m["cycles_run"] <= m["cycles_expected"]
    # every deadline is run or counted as skipped (the ends may differ by one each)
    assert abs(m["cycles_run"] + m["overruns"] - m["cycles_expected"]) <= 2
    assert m["active_cycles"] > 0


def test_the_figures_say_whether_the_compiled_modules_ran(figures: dict) -> None:
    off = os.environ.get(ENV) == "0"
    expected = f"off ({ENV}=0)" if off else check_build(BUILD_DIR, ROOT)[0]
    assert figures["measured"]["compiled"] == expected


def test_the_table_names_every_key() -> None:
    out = rda(*QUICK, "--sync-runs", "1", timeout=300)
    assert out.returncode == 0, out.stderr
    for key in KEYS:
        assert key in out.stdout, key
    assert "UTC" in out.stdout
    assert "node modules: " in out.stdout
    assert "also: the cycle by piece" in out.stdout and "SecOC" in out.stdout


def test_the_cycle_exercises_the_law_and_hands_frames_to_a_bus() -> None:
    figures = measure_cycle(50)
    assert figures["cycle_us_p50"] > figures["codec_floor_us_p50"] > 0
    bus = NullBus()
    try:
        import can

        bus.send(can.Message(arbitration_id=0x100, data=bytes(8)))
        assert bus.sent == 1 and bus.recv(timeout=0) is None
    finally:
        bus.shutdown()


def test_percentile_is_numpys_linear_percentile() -> None:
    rng = np.random.default_rng(1)
    values = list(rng.exponential(size=101))
    for q in (0, 1, 50, 99, 100):
        assert percentile(values, q) == pytest.approx(float(np.percentile(values, q)))
    assert math.isnan(percentile([], 50))


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--cycles", "0"], "--cycles"),
        (["--cycles-seconds", "-1"], "--cycles-seconds"),
        (["--sync-scenario", "nope"], "nope"),
    ],
)
def test_bad_options_are_one_line(args: list[str], needle: str) -> None:
    assert_usage_error(rda("bench", *args, timeout=60), needle)


def test_skipped_deadlines_are_told_apart_by_cause() -> None:
    from rda.bench import _RecordingClock

    clock = _RecordingClock()
    # cycle 1 on time; woken 25 ms late, work 0.2 ms: two deadlines gone (the machine's);
    # on time, work 15 ms: one gone (the loop's own)
    clock.deadlines_s = [0.01, 0.02, 0.05, 0.07]
    clock.lateness_s = [0.0, 0.025, 0.0, 0.0]
    clock.called_s = [0.0, 0.0102, 0.0452, 0.065]
    assert clock.skips_woken_late(0.01) == 2  # of the three skipped


def test_the_overruns_causes_are_consistent(figures: dict) -> None:
    m = figures["measured"]
    # those after a late wake-up are some of the skips; the loop's own are the rest
    assert 0 <= m["overruns_woken_late"] <= m["overruns"]
    assert m["overruns_work"] == m["overruns"] - m["overruns_woken_late"]
    assert m["lateness_us_max"] >= figures["lateness_us_p99"]
    assert m["bare_loop_lateness_us_max"] >= figures["bare_loop_lateness_us_p99"]
    assert m["bare_loop_overruns"] >= 0


def test_percentile_interpolates_between_ranks() -> None:
    """Between two ranks the figure is interpolated (a p99 of 300 cycles falls between
    two), as numpy's default does."""
    values = [3.0, 1.0, 4.0, 1.5, 9.0, 2.6]
    assert percentile(values, 50) == pytest.approx(2.8)  # halfway between 2.6 and 3.0
    for q in (10, 25, 90, 95, 99):
        assert percentile(values, q) == pytest.approx(float(np.percentile(values, q)))
