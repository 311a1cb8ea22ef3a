"""Exact zero-order-hold discretisation on numpy alone (no scipy on the node path).

The vehicle node steps its plant exactly over one plant period with the inputs held
(zero-order hold)::

    exp([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]

The matrix exponential is Higham's scaling and squaring with a diagonal Padé approximant
(N. J. Higham, "The scaling and squaring method for the matrix exponential revisited", SIAM
J. Matrix Anal. Appl. 26(4), 2005: Algorithm 2.3), the same method as ``scipy.linalg.expm``;
tests check the two agree to ~1e-13. Importing scipy costs a node process 0.1-0.3 s on the
host (20-70 s under the HIL tier's emulation), for one 7x7 exponential at start-up.

Both functions take a stack of matrices too (shape ``(..., n, n)``), for a batch of
vehicles with different parameters.
"""

from __future__ import annotations

import math
from typing import Final

import numpy as np
from numpy.typing import NDArray

__all__ = ["expm", "zoh"]

FloatArray = NDArray[np.float64]

#: Padé numerator coefficients b_0..b_m of degree m (Higham 2005, Table 2.3's degrees)
_PADE: Final[dict[int, tuple[float, ...]]] = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (
        17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0, 2162160.0,
        110880.0, 3960.0, 90.0, 1.0,
    ),
    13: (
        64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
        129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
        40840800.0, 960960.0, 16380.0, 182.0, 1.0,
    ),
}  # fmt: skip
#: the largest 1-norm for which degree m is accurate to double precision (Higham 2005, Table 2.3)
_THETA: Final[dict[int, float]] = {
    3: 1.495585217958292e-2,
    5: 2.539398330063230e-1,
    7: 9.504178996162932e-1,
    9: 2.097847961257068e0,
    13: 5.371920351148152e0,
}


def _pade_low(A: FloatArray, m: int, eye: FloatArray) -> tuple[FloatArray, FloatArray]:
    """U (odd part) and V (even part) of the degree-m Padé approximant, m in 3..9."""
    b = _PADE[m]
    A2 = A @ A
    power = eye  # A^(2k)
    u_sum = b[1] * eye
    v_sum = b[0] * eye
    for k in range(1, (m - 1) // 2 + 1):
        power = power @ A2
        u_sum = u_sum + b[2 * k + 1] * power
        v_sum = v_sum + b[2 * k] * power
    return A @ u_sum, v_sum


def _pade13(A: FloatArray, eye: FloatArray) -> tuple[FloatArray, FloatArray]:
    """U and V of the degree-13 approximant, evaluated as Higham's eq. (2.9)."""
    b = _PADE[13]
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A2 @ A4
    U = A @ (
        A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2)
        + b[7] * A6 + b[5] * A4 + b[3] * A2 + b[1] * eye
    )  # fmt: skip
    V = (
        A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2)
        + b[6] * A6 + b[4] * A4 + b[2] * A2 + b[0] * eye
    )  # fmt: skip
    return U, V


def expm(M: FloatArray) -> FloatArray:
    """The matrix exponential ``exp(M)`` by scaling and squaring with a Padé approximant.

    Parameters
    ----------
    M
        A real square matrix, or a stack of them (shape ``(..., n, n)``).

    Returns
    -------
    numpy.ndarray
        ``exp(M)``, the same shape.

    Raises
    ------
    ValueError
        ``M`` is not square or not finite.

    Examples
    --------
    >>> import numpy as np
    >>> float(expm(np.array([[0.0, 1.0], [0.0, 0.0]]))[0, 1])  # exp of a nilpotent: I + M
    1.0
    """
    M = np.asarray(M, dtype=np.float64)
    if M.ndim < 2 or M.shape[-1] != M.shape[-2]:
        raise ValueError(f"expected a square matrix (..., n, n), but got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ValueError("expected a finite matrix, but it has inf or nan entries")
    n = M.shape[-1]
    eye = np.broadcast_to(np.eye(n), M.shape)
    # One degree and one scaling for the whole stack: the largest 1-norm decides.
    norm = float(np.max(np.sum(np.abs(M), axis=-2))) if M.size else 0.0
    for m in (3, 5, 7, 9):
        if norm <= _THETA[m]:
            U, V = _pade_low(M, m, eye)
            low: FloatArray = np.asarray(np.linalg.solve(V - U, V + U), dtype=np.float64)
            return low
    s = max(0, math.ceil(math.log2(norm / _THETA[13])))
    U, V = _pade13(M / 2.0**s, eye)
    R: FloatArray = np.asarray(np.linalg.solve(V - U, V + U), dtype=np.float64)
    for _ in range(s):
        R = R @ R
    return R


def zoh(A: FloatArray, B: FloatArray, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretisation of ``x' = A x + B u`` over ``dt_s``.

    Returns ``(Ad, Bd)`` with ``x[k+1] = Ad x[k] + Bd u[k]``, from the exponential of the
    augmented matrix ``[[A, B], [0, 0]] dt``. ``A`` is ``(..., n, n)``, ``B`` ``(..., n, m)``.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    n, m = A.shape[-1], B.shape[-1]
    if B.shape[-2] != n:
        raise ValueError(f"expected B with {n} rows (A is {n}x{n}), but got shape {B.shape}")
    stack = np.broadcast_shapes(A.shape[:-2], B.shape[:-2])
    aug = np.zeros((*stack, n + m, n + m))
    aug[..., :n, :n] = A * dt_s
    aug[..., :n, n:] = B * dt_s
    E = expm(aug)
    return E[..., :n, :n].copy(), E[..., :n, n:].copy()
