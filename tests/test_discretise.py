"""The numpy-only matrix exponential and ZOH against scipy.linalg.expm (an independent
implementation), on the plants the vehicle node builds and on matrices of every norm range."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from vehicle_model.discretise import expm, zoh
from vehicle_model.model import vehicle_road_model
from vehicle_model.params import NOMINAL, table1_corners
from vehicle_sim.plant import LinearPlant


@pytest.mark.parametrize(
    ("scale", "rtol"),
    # up to 40: 3 squarings; at 900 (8 squarings, entries ~1e115) each squaring doubles the
    # relative rounding of both implementations, so they agree to ~1e-10 only
    [(1e-4, 1e-12), (1e-2, 1e-12), (0.2, 1e-12), (0.9, 1e-12), (2.0, 1e-12), (5.0, 1e-12),
     (40.0, 1e-12), (900.0, 1e-9)],
)  # fmt: skip
def test_expm_matches_scipy_at_every_pade_degree(scale: float, rtol: float) -> None:
    rng = np.random.default_rng(int(scale * 1000))
    for _ in range(20):
        M = rng.standard_normal((6, 6))
        M *= scale / np.abs(M).sum(axis=0).max()  # 1-norm = scale: picks the degree
        expected = sla.expm(M)
        np.testing.assert_allclose(expm(M), expected, rtol=rtol, atol=rtol * np.abs(expected).max())


def test_expm_of_known_matrices() -> None:
    np.testing.assert_array_equal(expm(np.zeros((3, 3))), np.eye(3))
    t = 0.7
    rot = expm(np.array([[0.0, -t], [t, 0.0]]))
    np.testing.assert_allclose(rot, [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]], atol=1e-15)


def test_expm_of_a_stack_equals_each_matrix() -> None:
    rng = np.random.default_rng(3)
    stack = rng.standard_normal((5, 4, 4)) * np.array([0.01, 0.3, 1.0, 3.0, 20.0])[:, None, None]
    got = expm(stack)
    for M, E in zip(stack, got, strict=True):
        np.testing.assert_allclose(E, sla.expm(M), rtol=1e-12, atol=1e-13 * np.abs(E).max())


def test_expm_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="square"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="finite"):
        expm(np.array([[np.nan]]))


@pytest.mark.parametrize("dt_s", [1e-3, 1e-2])
def test_plant_zoh_matches_scipy_at_every_corner(dt_s: float) -> None:
    for params in [NOMINAL, *table1_corners()]:
        plant = LinearPlant(params, dt_s)
        mdl = vehicle_road_model(params)
        A = np.zeros((5, 5))
        A[:4, :4] = mdl.A
        A[4, :] = [1.0, 0.0, 0.0, params.u, 0.0]
        B = np.zeros((5, 2))
        B[:4, 0:1] = mdl.B
        B[:4, 1:2] = mdl.E
        M = np.zeros((7, 7))
        M[:5, :5] = A * dt_s
        M[:5, 5:] = B * dt_s
        E = sla.expm(M)
        np.testing.assert_allclose(plant._Ad, E[:5, :5], rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(plant._Bd, E[:5, 5:], rtol=1e-12, atol=1e-16)
        Ad, Bd = zoh(A, B, dt_s)
        np.testing.assert_array_equal(Ad, plant._Ad)
        np.testing.assert_array_equal(Bd, plant._Bd)
