"""Controller order reduction and discretisation.

``hinfsyn`` returns controllers with non-physical fast poles (near -1e9 rad/s with the paper's
weights). Under Tustin such a pole maps to about z = -1, a ringing mode, so it is removed
first by modal residualisation: the fast modes are assumed to settle instantly, which keeps
the DC gain and the response below the cut-off exactly.
"""

from __future__ import annotations

import control as ct
import numpy as np
import scipy.linalg as sla

#: modes faster than this [rad/s] are residualised; 100 Hz sampling has Nyquist 314 rad/s
FAST_POLE_CUTOFF_RAD_S = 1.0e4


def residualise_fast_modes(
    K: ct.StateSpace, cutoff_rad_s: float = FAST_POLE_CUTOFF_RAD_S
) -> ct.StateSpace:
    """Remove the modes with ``|Re p| > cutoff`` by singular perturbation."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D))
    T, Z, n_slow = sla.schur(A, output="real", sort=lambda re, im: abs(re) <= cutoff_rad_s)
    n_slow = int(n_slow)
    if n_slow == A.shape[0]:
        return K
    T11, T12, T22 = T[:n_slow, :n_slow], T[:n_slow, n_slow:], T[n_slow:, n_slow:]
    # Block-diagonalise: x = [I X; 0 I] xi with T11 X - X T22 = -T12 (a Sylvester equation).
    X = sla.solve_sylvester(T11, -T22, -T12)
    Bz, Cz = Z.T @ B, C @ Z
    B1 = Bz[:n_slow] - X @ Bz[n_slow:]
    B2 = Bz[n_slow:]
    C1 = Cz[:, :n_slow]
    C2 = Cz[:, :n_slow] @ X + Cz[:, n_slow:]
    # Fast block settles: 0 = T22 x2 + B2 e  ->  x2 = -T22^-1 B2 e.
    D_red = D - C2 @ np.linalg.solve(T22, B2)
    return ct.ss(T11, B1, C1, D_red)


def discretise(K: ct.StateSpace, dt_s: float) -> ct.StateSpace:
    """Tustin (bilinear) discretisation at the gateway's sample time."""
    return ct.sample_system(K, dt_s, method="tustin")
