"""The control law: the same object for one vehicle and for N, exact zeros."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import load_bank

BANK = load_bank()


def drive(law: ControlLaw, y: np.ndarray, dd: np.ndarray, u: float | np.ndarray) -> list:
    out = []
    applied = 0.0 if law.scalar else np.zeros(law.n)
    for k in range(y.shape[0]):
        dc = law.step(y[k], dd[k], applied, u)
        applied = dc if law.scalar else dc.copy()
        out.append(dc if law.scalar else dc.copy())
    return out


@pytest.mark.parametrize("method", list(Method))
def test_batch_equals_scalar(method: Method) -> None:
    rng = np.random.default_rng(1)
    steps, n = 300, 5
    y = np.cumsum(rng.normal(0, 0.05, (steps, n)), axis=0) + np.linspace(0, 6, n)
    dd = rng.normal(0, 1e-3, (steps, n))
    speeds = np.array([15.0, 19.0, 25.0, 31.0, 35.0])
    batch = ControlLaw(BANK, LawConfig(method=method), n=n)
    got = np.array(drive(batch, y, dd, speeds))
    for i in range(n):
        one = ControlLaw(BANK, LawConfig(method=method))
        ref = np.array(drive(one, y[:, i], dd[:, i], float(speeds[i])))
        np.testing.assert_array_equal(got[:, i], ref)  # bit-identical, not merely close


def test_proposed_is_exactly_zero_inside_the_safe_region() -> None:
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED, y_L_m=3.75))
    t = np.arange(1000) * BANK.dt_s
    for k, tk in enumerate(t):
        y = 3.7 * np.sin(0.5 * tk)  # anywhere inside +-y_L, whatever the driver does
        assert law.step(y, 0.01 * np.cos(tk), 0.0, 25.0) == 0.0, k
    assert np.all(law.state == 0.0)


def test_proposed_acts_outside_and_releases() -> None:
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED, y_L_m=3.75))
    dc = law.step(4.5, 0.0, 0.0, 25.0)
    assert dc < 0.0  # steer back toward the centre (y_la positive = left of the centreline)
    assert law.y_d_m == 3.75 and law.error_m == pytest.approx(-0.75)


def test_indirect_and_none() -> None:
    ind = ControlLaw(BANK, LawConfig(method=Method.INDIRECT))
    assert ind.step(1.0, 0.5, 0.0, 25.0) == 0.0
    assert ind.step(5.0, 0.0, 0.0, 25.0) != 0.0
    none = ControlLaw(BANK, LawConfig(method=Method.NONE))
    assert none.step(50.0, 0.1, 0.0, 25.0) == 0.0


def test_direct_acts_on_model_error_in_the_safe_region() -> None:
    law = ControlLaw(BANK, LawConfig(method=Method.DIRECT))
    out = [law.step(0.0, 0.001, 0.0, 25.0) for _ in range(100)]
    # G_hat delta_d grows while the measured y_la stays 0: that difference becomes action
    assert max(abs(v) for v in out) > 0.0


def test_band_switch_only_at_rest() -> None:
    law = ControlLaw(BANK, LawConfig())
    law.step(5.0, 0.0, 0.0, 17.0)
    band = int(law.band)
    law.step(5.0, 0.0, 0.0, 33.0)  # controller state is nonzero: keep the band
    assert int(law.band) == band
    law.reset()
    law.step(0.0, 0.0, 0.0, 33.0)
    assert int(law.band) == BANK.band_index(33.0)


def test_a_batch_step_works_in_a_few_vehicle_arrays_not_copies_of_its_history() -> None:
    """The batch law's step makes its temporaries per operation, a handful of arrays of n at a
    time; it never copies the ring of past estimates (51 arrays of n)."""
    n = 200_000
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED), n=n)
    y = np.linspace(-6, 6, n)
    dd = np.zeros(n)
    ap = np.zeros(n)
    u = np.full(n, 25.0)
    for _ in range(3):
        law.step(y, dd, ap, u)
    tracemalloc.start()
    tracemalloc.reset_peak()
    for _ in range(20):
        law.step(y, dd, ap, u)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    one_array = 8 * n
    assert law._hist.nbytes == 51 * one_array
    assert peak < 16 * one_array, peak / one_array


@pytest.mark.parametrize("speed", [15.0, 22.0, 35.0])
def test_estimator_model_is_the_zoh_of_eq20(speed: float) -> None:
    """The law's closed-form G_hat (per vehicle, per speed) equals python-control's ZOH
    discretisation of the reduced model of eq. (20) with eq. (21)'s simplified f1."""
    import control as ct

    from vehicle_model.params import NOMINAL
    from vehicle_model.reduced import reduced_model

    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED))
    law.step(0.0, 0.0, 0.0, speed)
    r = reduced_model(NOMINAL.replace(u=speed), keep_mass_term=False)
    d = ct.sample_system(ct.ss(r.A, r.B, r.C, 0.0), BANK.dt_s, method="zoh")
    np.testing.assert_allclose(np.asarray(d.A), [[1.0, speed * BANK.dt_s], [0.0, 1.0]])
    np.testing.assert_allclose(law.ghat_input_gains, np.asarray(d.B).ravel(), rtol=1e-12)


# --- anti-windup (limit_to) ---------------------------------------------------------------


def test_limit_to_moves_the_state_as_if_the_error_had_been_the_realisable_one() -> None:
    """Hanus's conditioning, checked against the law itself: after a step with error e1 whose
    request u1 was limited to u, the state equals that of a law that saw the error
    e_r = e1 + (u - u1) / D instead, and that law's output was exactly u."""
    y_L = LawConfig().y_L_m
    limited, reference = (ControlLaw(BANK, LawConfig(method=Method.INDIRECT)) for _ in range(2))
    for law in (limited, reference):  # the same history: a few steps outside the safe region
        for y in (3.9, 4.0, 4.1):
            law.step(y, 0.0, 0.0, 25.0)
    y1 = 4.3  # INDIRECT: e = sat(y) - y = y_L - y outside
    u1 = limited.step(y1, 0.0, 0.0, 25.0)
    assert isinstance(u1, float)
    u = 0.5 * u1  # what the limiter let out
    limited.limit_to(u)
    d = float(limited.feedthrough)
    e_r = (y_L - y1) + (u - u1) / d
    assert reference.step(y_L - e_r, 0.0, 0.0, 25.0) == pytest.approx(u, rel=1e-12)
    np.testing.assert_allclose(limited.state, reference.state, rtol=1e-12, atol=1e-15)
    assert float(limited.delta_C_rad) == u


def test_limit_to_leaves_an_unlimited_vehicle_bit_for_bit() -> None:
    law = ControlLaw(BANK, LawConfig(method=Method.INDIRECT), n=3)
    y = np.array([3.9, 4.5, 0.0])
    out = law.step(y, np.zeros(3), np.zeros(3), np.full(3, 25.0))
    assert not isinstance(out, float)
    before = law.state
    sent = out.copy()
    sent[1] *= 0.5  # only vehicle 1 was limited
    law.limit_to(sent)
    np.testing.assert_array_equal(law.state[[0, 2]], before[[0, 2]])
    assert not np.array_equal(law.state[1], before[1])


def test_anti_windup_is_what_keeps_a_law_that_leans_on_the_limits_from_winding_up() -> None:
    """The paper-variant controller (hinf-2026) asks for up to 20 deg; the gateway lets out
    1.47 deg at 25 m/s. Without anti-windup its states integrate what the car never got and the
    car swings far off (fig9, Table 1's most responsive car: 21 m); conditioned on the limited
    output it stays within 8 m. (It still leaves the road: why the design changed. The default
    lead-lag rarely reaches the limits, and is the same with and without: 4.26 m.)"""
    from rda.simulation import simulate
    from vehicle_model.params import NOMINAL
    from vehicle_sim.scenarios import SCENARIOS

    car = NOMINAL.replace(m=1100.0, Iz=2550.0, Cf=100000.0, Cr=80000.0)
    old = load_bank("hinf-2026")
    peak = {
        aw: simulate(SCENARIOS["fig9"], "proposed", car, old, anti_windup=aw).summary[
            "max_abs_y_cg_m"
        ]
        for aw in (True, False)
    }
    assert peak[True] < 0.5 * peak[False]
    lead = {
        aw: simulate(SCENARIOS["fig9"], "proposed", car, anti_windup=aw).summary["max_abs_y_cg_m"]
        for aw in (True, False)
    }
    assert not any(v > 5.35 for v in lead.values())  # the default stays on the road either way


@pytest.mark.parametrize("method", list(Method))
def test_a_batch_never_hands_back_the_callers_arrays(method: Method) -> None:
    """rda.batch writes into the law's estimate after a step (where no law ran, it keeps the
    one before). Expected: that never changes the caller's inputs, nor another output."""
    n = 4
    law = ControlLaw(BANK, LawConfig(method=method), n=n)
    y = np.array([0.5, 4.0, -4.5, 6.0])
    inputs = (y, np.zeros(n), np.zeros(n), np.full(n, 25.0))
    kept = [a.copy() for a in inputs]
    for _ in range(3):
        out = law.step(*inputs)
        assert not isinstance(out, float)
        before = out.copy()
        law.y_la_desired_est_m[...] = 99.0
        law.y_d_m[...] = 99.0
        for a, b in zip(inputs, kept, strict=True):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(law.delta_C_rad, before)
    law.reset()
    law.y_la_desired_est_m[...] = 99.0
    assert not np.any(law.delta_C_rad) and not np.any(law.error_m)
