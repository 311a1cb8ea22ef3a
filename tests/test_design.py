"""The controller design: the paper-faithful variant's findings, the certified default, and the
packaged controller bank being in step with the design code."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest

if os.environ.get("CI") == "true":
    import slycot  # noqa: F401  # CI installs the design extra: a missing slycot is a failure
pytest.importorskip("slycot", reason="the design tests need the design extra (slycot)")

import control as ct

from controller_design.design import CERTIFY_SPEEDS_MPS, DesignReport, design
from controller_design.reduction import residualise_fast_modes
from controller_design.synthesis import generalized_plant
from controller_design.weights import paper_weights
from gateway.controller import load_bank
from vehicle_model.params import CHECK_SPEEDS_MPS

pytestmark = pytest.mark.design


def _design(variant: str, **kw: object) -> DesignReport:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return design(variant, **kw)  # type: ignore[arg-type]


@pytest.fixture(scope="module")
def leadlag() -> DesignReport:
    """The default, certified on the full grid (16 corners x 15..35 m/s in 1 m/s steps), on
    two local processes as ``rda design`` certifies it."""
    from rda.workers import local_map

    with local_map(2) as map_plants:
        return _design("leadlag", map_plants=map_plants)


@pytest.fixture(scope="module")
def scheduled() -> DesignReport:
    """hinf-2026, the H-infinity bank packaged before issue 8 (sampled check at 3 speeds)."""
    return _design("hinf-2026", sampled_speeds_mps=CHECK_SPEEDS_MPS)


@pytest.fixture(scope="module")
def paper() -> DesignReport:
    return _design("paper", sampled_speeds_mps=CHECK_SPEEDS_MPS)


def freq_response(ss: dict, dt: float | None, omega: np.ndarray) -> np.ndarray:
    sys = (
        ct.ss(*(np.atleast_2d(ss[k]) for k in "ABCD"), dt)
        if dt
        else ct.ss(*(np.atleast_2d(ss[k]) for k in "ABCD"))
    )
    return np.squeeze(sys(np.exp(1j * omega * dt) if dt else 1j * omega))


def test_paper_variant_findings(paper: DesignReport) -> None:
    j = paper.to_json()
    # gamma >= |W_u(0) W_d(0)| = 1 structurally (controller_design/synthesis.py); hinfsyn: ~1.076
    assert 1.0 <= j["gamma"] < 1.2
    assert j["robust_stability_peak"] < 1.0  # against the paper's own W_m ...
    assert not j["uncertainty_bound_holds"]  # ... which does not bound the true error
    assert paper.bands[0].bound.worst_ratio > 3.0
    assert not j["stable_at_all_corners"]  # and some Table 1 corners go unstable
    assert j["unstable_corners"]
    assert all(c["Cr"] == 80_000 or c["u"] == 35 for c in j["unstable_corners"])


def test_hinf_2026_is_certified_only_for_a_10_ms_camera(scheduled: DesignReport) -> None:
    """Its continuous and 100 Hz certificates hold; the loop as it runs (25 Hz camera, 80 ms
    latency, 20 ms actuator) is unstable: the reason for the new default."""
    j = scheduled.to_json()
    assert j["stable_at_all_corners"]
    assert not j["stable_sampled_default_chain"]
    assert not j["stable_to_camera_latency_max"]
    assert j["certified_camera_latency_s"] is None or j["certified_camera_latency_s"] < 0.05


def test_scheduled_default_is_certified(scheduled: DesignReport) -> None:
    j = scheduled.to_json()
    assert j["robust_stability_peak"] < 1.0
    assert j["uncertainty_bound_holds"]
    assert j["stable_at_all_corners"] and j["corners_checked"] == 48
    assert j["sample_time_s"] == 0.01
    for key in ("gamma", "controller_order"):
        assert key in j


def test_fast_poles_are_removed(scheduled: DesignReport) -> None:
    for b in scheduled.bands:
        assert np.max(np.abs(b.K_full.poles())) > 1e6  # hinfsyn's non-physical pole
        assert np.max(np.abs(b.K.poles())) < 1e4
        assert np.all(np.abs(b.K_d.poles()) < 1.0)
        assert np.min(np.real(b.K_d.poles())) > -0.5  # nothing near z = -1
        omega = np.logspace(-3, 2, 100)
        full, red = (np.squeeze(k(1j * omega)) for k in (b.K_full, b.K))
        np.testing.assert_allclose(red, full, rtol=1e-4)


def test_interconnection_has_the_named_channels() -> None:
    from vehicle_model.params import NOMINAL
    from vehicle_model.reduced import reduced_model

    r = reduced_model(NOMINAL)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        P = generalized_plant(ct.ss(r.A, r.B, r.C, 0), paper_weights())
    assert P.ninputs == 4 and P.noutputs == 3  # [y_d, d, n, delta_C] -> [z_s, z_u, e]
    assert P.nstates == 7  # G_hat 2 + W_s, W_u, W_d, W_n, G_ref 1 each
    # e = y_d - y_la - W_n n : unit feedthrough from y_d, -W_n(inf) from n
    np.testing.assert_allclose(P.D[2, :3], [1.0, 0.0, -0.01])


# --------------------------------------------------------------------- the default: leadlag
def test_leadlag_sampled_loop_targets(leadlag: DesignReport) -> None:
    """Issue 8's targets for the loop as it runs, at every corner x 15..35 m/s (1 m/s)."""
    j = leadlag.to_json()
    assert j["sampled_plants_checked"] == 16 * 21
    assert j["sampled_speeds_mps"] == list(CERTIFY_SPEEDS_MPS)
    assert j["loop_timing"] == {
        "gateway_period_s": 0.01,
        "camera_period_s": 0.04,
        "camera_latency_s": 0.08,
        "actuator_latency_s": 0.02,
    }
    assert j["stable_sampled_default_chain"]
    assert j["certified_camera_latency_s"] >= 0.1 and j["stable_to_camera_latency_max"]
    assert j["min_delay_margin_s"] >= 0.15
    assert j["min_damping_ratio"] >= 0.3
    assert j["min_damping_ratio_lane_keeping"] >= 0.4
    assert j["min_gain_margin_db"] >= 6.0
    assert j["min_phase_margin_deg"] >= 45.0
    for key in ("delay_margin_s", "phase_margin_deg", "gain_margin_db", "damping_ratio"):
        assert set(j["worst"][key]) == {"m", "Iz", "Cf", "Cr", "u", "value"}
    # the old keys stay
    assert j["stable_at_all_corners"] and j["corners_checked"] == 48
    for key in ("gamma", "robust_stability_peak", "controller_order", "uncertainty_bound_holds"):
        assert key in j


def test_the_certification_on_a_pool_is_the_one_in_this_process(leadlag: DesignReport) -> None:
    """Each plant is certified on its own: the pool's results (the fixture's) are the ones
    this process gives, exactly and in the same order, and each is counted as it comes."""
    from controller_design.design import check_sampled
    from rda.workers import local_map

    speeds = (15.0, 35.0)
    here = check_sampled(leadlag, speeds)
    pooled = [r for r in leadlag.sampled if r.params.u in speeds]
    assert len(here) == 32 and here == pooled
    counted: list[tuple[int, int]] = []
    with local_map(2, lambda done, total: counted.append((done, total))) as map_plants:
        assert check_sampled(leadlag, (35.0,), map_plants=map_plants) == here[16:]
    assert counted == [(k, 16) for k in range(1, 17)]


def test_a_worker_killed_in_the_certification_is_one_line() -> None:
    """A pool worker that dies (killed, out of memory) ends the map with one error naming
    it, not ``BrokenProcessPool``'s traceback, and leaves no worker behind."""
    import multiprocessing

    from rda.workers import local_map
    from rda_base.errors import WorkerLostError

    before = set(multiprocessing.active_children())
    with (
        pytest.raises(WorkerLostError, match="a local worker process ended while it ran"),
        local_map(2) as map_plants,
    ):
        list(map_plants(os._exit, [3, 3]))
    assert set(multiprocessing.active_children()) <= before


def test_leadlag_export_states_its_design_latency(leadlag: DesignReport) -> None:
    e = leadlag.export(25.0)
    assert e["input"] == "e = y_d - y_la [m]" and e["output"] == "delta_C [rad]"
    assert e["designed_for"]["camera_latency_s"] == 0.08
    assert e["designed_for"]["certified_camera_latency_s"] >= 0.1


def test_lifted_loop_without_camera_hold_is_the_plain_discrete_loop() -> None:
    """Independent check of the lifting: a 100 Hz camera without latency gives the poles of
    python-control's feedback of the ZOH plant and the discrete controller."""
    from controller_design.leadlag import leadlag as make_leadlag
    from controller_design.sampled_loop import DiscreteController, LoopTiming, monodromy
    from controller_design.uncertainty import plant_tf
    from vehicle_model.params import NOMINAL

    K_d = ct.sample_system(make_leadlag(25.0, 2.0), 0.01, method="tustin")
    p = NOMINAL
    timing = LoopTiming(camera_period_s=0.01, camera_latency_s=0.0, actuator_latency_s=0.0)
    M = monodromy(p, DiscreteController.of(K_d), timing)
    G_d = ct.sample_system(plant_tf(p), 0.01, method="zoh")
    want = np.sort_complex(np.asarray(ct.feedback(G_d * K_d, 1).poles()))
    got = np.linalg.eigvals(M)
    got = np.sort_complex(got[np.abs(got) > 1e-12])
    np.testing.assert_allclose(np.abs(got), np.abs(want), atol=1e-9)


@pytest.mark.parametrize(("name", "variant"), [(None, "leadlag"), ("hinf-2026", "hinf-2026")])
def test_packaged_banks_are_up_to_date(
    request: pytest.FixtureRequest, name: str | None, variant: str
) -> None:
    """Fails when the design code changes and a packaged bank is not regenerated
    (`rda design --bank gateway/data/controller_bank.json`, and with `--variant hinf-2026
    --bank gateway/data/controller_bank_hinf2026.json`)."""
    report = request.getfixturevalue("leadlag" if variant == "leadlag" else "scheduled")
    packaged = load_bank(name)
    fresh = json.loads(json.dumps(report.bank()))
    assert packaged.variant == fresh["variant"]
    assert len(packaged.bands) == len(fresh["bands"])
    omega = np.logspace(-3, np.log10(300), 80)
    for got, want in zip(packaged.bands, fresh["bands"], strict=True):
        assert [got.u_lo_mps, got.u_hi_mps] == want["speed_band_mps"]
        assert got.gamma == pytest.approx(want["gamma"], rel=1e-6)
        dt = want["discrete"]["dt"]
        # The synthesis (slycot's Riccati solvers on LAPACK/BLAS) is not bit-reproducible
        # across CPUs: on an AVX-512 EPYC (2026-12-24) the fresh banks' responses differed from
        # the packaged ones by up to 2.2e-5, relative, at 1e-3 rad/s (1e-6 and 2e-5 failed).
        # Changing W_u's gain of 30 by 0.1 % moves the 15-20 m/s band's response by 9.2e-4,
        # by 0.01 %, 9.1e-5: 1e-4 catches a change of the design of ~0.01 % or more.
        np.testing.assert_allclose(
            freq_response(got.discrete.to_json(), dt, omega),
            freq_response(want["discrete"], dt, omega),
            rtol=1e-4,
        )


def test_export_format(scheduled: DesignReport) -> None:
    assert "designed_for" in scheduled.export(25.0)
    e = scheduled.export(25.0)
    assert set(e["continuous"]) == {"A", "B", "C", "D"}
    assert set(e["discrete"]) == {"A", "B", "C", "D", "dt"}
    for key in ("gamma", "weights", "python_control_version", "slycot_version"):
        assert key in e
    assert e["speed_band_mps"] == [25.0, 30.0]


def test_residualisation_keeps_dc_gain() -> None:
    K = ct.ss([[-1.0, 0.0], [0.0, -1e9]], [[1.0], [1e9]], [[1.0, 1.0]], [[0.0]])
    Kr = residualise_fast_modes(K)
    assert Kr.nstates == 1
    assert complex(Kr(0)).real == pytest.approx(complex(K(0)).real)


def test_design_plots(leadlag: DesignReport, tmp_path: Path) -> None:
    """`rda design --plot DIR`: Fig. 6, Fig. 7 and the loop margins per corner, as PNGs."""
    from rda.design_plots import write_design_plots

    written = write_design_plots(leadlag, tmp_path)
    assert [p.name for p in written] == [
        "fig6-frequency-responses.png",
        "fig7-uncertainty.png",
        "loop-margins.png",
    ]
    for p in written:
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("option", "value", "needle"),
    [("--export", "/proc/no-such/x.json", "--export"), ("--bank", "/proc/no-such/b.json", "--bank"),
     ("--plot", "/proc/version", "expected a folder")],
)  # fmt: skip
def test_an_output_that_cannot_be_written_is_one_line_before_the_design(
    option: str, value: str, needle: str
) -> None:
    """Checked before the design's work: ``--export`` to a folder that cannot be made was a
    traceback after it."""
    from tests.cli_util import assert_usage_error, rda

    out = rda("design", option, value, timeout=60)
    assert_usage_error(out, needle)
    assert " .. " not in out.stderr  # no design progress: it stopped before the work


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--dt", "1e-300"], "--dt in [0.001, 1] s"),  # numpy's dimension error; 1e-8: 728 TiB
        (["--export", "SAME", "--bank", "SAME"], "--bank SAME is also --export"),
        (["--export", "SAME", "--plot", "SAME"], "--plot SAME is also --export"),
        (["--sensor", "camera_noise_m=0.3"], "--sensor camera_noise_m: the design's loop takes"),
        (["--sensor", "camera_latency_s=0.2", "--latency-max", "0.1"], "above --latency-max"),
    ],
)
def test_a_design_it_cannot_do_as_asked_is_one_line_before_the_work(
    args: list[str], needle: str, tmp_path: Path
) -> None:
    """Each was taken: a design that ran for minutes and then one output replaced the
    other (or a traceback: --plot made --export's file a folder), or settings the design
    does not model, ignored."""
    from tests.cli_util import assert_usage_error, rda

    same = str(tmp_path / "x.json")
    out = rda("design", *[same if a == "SAME" else a for a in args], timeout=60)
    assert_usage_error(out, needle.replace("SAME", same))
    assert " .. " not in out.stderr and not (tmp_path / "x.json").exists()
