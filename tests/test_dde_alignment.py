"""The DDE with a delayed camera: eq. (15) subtracts G_hat delta_C at the camera's exposure
instant, so a delayed camera never makes a phantom "unsafe" estimate."""

from __future__ import annotations

import numpy as np
import pytest

from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import load_bank
from vehicle_model.params import NOMINAL
from vehicle_model.reduced import reduced_model

BANK = load_bank()
DT = BANK.dt_s
U = 25.0


def ghat_zoh() -> tuple[np.ndarray, np.ndarray]:
    """The law's own G_hat (eq. 20 with eq. 21's f1), ZOH at the gateway period."""
    r = reduced_model(NOMINAL.replace(u=U), keep_mass_term=False)
    Ad = np.array([[1.0, U * DT], [0.0, 1.0]])
    b1, b2 = float(r.B[0, 0]), float(r.B[1, 0])
    Bd = np.array([b1 * DT + U * b2 * DT**2 / 2, b2 * DT])
    return Ad, Bd


@pytest.mark.parametrize("delay", [0, 4, 8, 10, 13])
def test_no_phantom_estimate_when_the_plant_is_the_model(delay: int) -> None:
    """Driver at rest, plant == G_hat, camera ``delay`` periods late and held at 25 Hz: the
    driver's true path is 0, and the aligned DDE says 0 (to rounding) while it corrects."""
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED))
    Ad, Bd = ghat_zoh()
    x = np.array([4.5, 0.0])  # start outside y_L so that the controller acts
    ys = [x[0]]
    held = age = 0.0
    applied = 0.0
    ests = []
    for k in range(800):
        if k % 4 == 0:  # a camera frame: the exposure ``delay`` periods ago
            held = ys[max(0, k - delay)]
            age = delay * DT
        else:
            age += DT
        dc = law.step(held, 0.0, applied, U, age)
        ests.append(float(law.y_la_desired_est_m))
        applied = float(dc)
        x = Ad @ x + Bd * applied
        ys.append(float(x[0]))
    ests_arr = np.array(ests)
    # the estimate is the initial offset (the driver's own path, held since t = 0) all along
    np.testing.assert_allclose(ests_arr[delay + 4 :], 4.5, atol=1e-9)


def test_unaligned_dde_would_see_a_phantom() -> None:
    """The same run told the camera is fresh (age 0): the estimate moves with the correction."""
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED))
    Ad, Bd = ghat_zoh()
    x = np.array([4.5, 0.0])
    ys = [x[0]]
    applied = 0.0
    ests = []
    for k in range(400):
        held = ys[max(0, k - 8)]
        law.step(held, 0.0, applied, U, 0.0)
        ests.append(float(law.y_la_desired_est_m))
        applied = float(law.delta_C_rad)
        x = Ad @ x + Bd * applied
        ys.append(float(x[0]))
    assert np.max(np.abs(np.array(ests) - 4.5)) > 0.05


def test_age_is_per_vehicle_and_batch_equals_scalar() -> None:
    rng = np.random.default_rng(3)
    steps, n = 300, 4
    y = 3.0 + np.cumsum(rng.normal(0, 0.05, (steps, n)), axis=0)
    dd = rng.normal(0, 1e-3, (steps, n))
    ages = np.array([0.0, 0.05, 0.08, 0.13])
    for method in (Method.PROPOSED, Method.DIRECT):
        batch = ControlLaw(BANK, LawConfig(method=method), n=n)
        got = []
        applied = np.zeros(n)
        for k in range(steps):
            got.append(batch.step(y[k], dd[k], applied, 25.0, ages + (k % 4) * DT).copy())
            applied = got[-1]
        for i in range(n):
            one = ControlLaw(BANK, LawConfig(method=method))
            a = 0.0
            for k in range(steps):
                a = one.step(float(y[k, i]), float(dd[k, i]), a, 25.0, ages[i] + (k % 4) * DT)
                assert a == got[k][i]  # bit-identical


def test_exact_zero_inside_the_safe_region_with_any_age() -> None:
    law = ControlLaw(BANK, LawConfig(method=Method.PROPOSED))
    for k in range(1000):
        y = 3.7 * np.sin(0.5 * k * DT)
        assert law.step(y, 0.01, 0.0, 25.0, 0.08 + (k % 4) * DT) == 0.0
