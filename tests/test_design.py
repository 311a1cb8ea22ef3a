"""The controller design: the paper-faithful variant's findings, the certified default, and the
packaged controller bank being in step with the design code."""

from __future__ import annotations

import json
import os
import warnings

import numpy as np
import pytest

if os.environ.get("CI") == "true":
    import slycot  # noqa: F401  # CI installs the design extra: a missing slycot is a failure
pytest.importorskip("slycot", reason="the design tests need the design extra (slycot)")

import control as ct

from controller_design.design import DesignReport, design
from controller_design.reduction import residualise_fast_modes
from controller_design.synthesis import generalized_plant
from controller_design.weights import paper_weights
from gateway.controller import load_bank

pytestmark = pytest.mark.design


@pytest.fixture(scope="module")
def scheduled() -> DesignReport:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return design("scheduled")


@pytest.fixture(scope="module")
def paper() -> DesignReport:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        return design("paper")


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


def test_packaged_bank_is_up_to_date(scheduled: DesignReport) -> None:
    """Fails when the design code changes and gateway/data/controller_bank.json is not
    regenerated (`rda design --bank gateway/data/controller_bank.json`)."""
    packaged = load_bank()
    fresh = json.loads(json.dumps(scheduled.bank()))
    assert packaged.variant == fresh["variant"]
    assert len(packaged.bands) == len(fresh["bands"])
    omega = np.logspace(-3, np.log10(300), 80)
    for got, want in zip(packaged.bands, fresh["bands"], strict=True):
        assert [got.u_lo_mps, got.u_hi_mps] == want["speed_band_mps"]
        assert got.gamma == pytest.approx(want["gamma"], rel=1e-6)
        dt = want["discrete"]["dt"]
        np.testing.assert_allclose(
            freq_response(got.discrete.to_json(), dt, omega),
            freq_response(want["discrete"], dt, omega),
            rtol=1e-6,
        )


def test_export_format(scheduled: DesignReport) -> None:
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
