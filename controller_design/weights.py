"""The weighting functions of the H-infinity design (Section 4, Fig. 8) and eq. (23).

Each weight is a python-control transfer function of ``s`` [rad/s].
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import control as ct


def _s() -> ct.TransferFunction:
    return ct.tf([1.0, 0.0], [1.0])


@dataclass(frozen=True)
class Weights:
    """Fig. 8's weights, plus the multiplicative uncertainty weight of eq. (23)."""

    G_ref: ct.TransferFunction  #: reference model: the desired y_la response to y_d
    W_s: ct.TransferFunction  #: model-matching error weight
    W_u: ct.TransferFunction  #: actuator (correction angle) weight
    W_d: ct.TransferFunction  #: driver steering, a disturbance at the plant input
    W_n: ct.TransferFunction  #: camera noise
    W_m: ct.TransferFunction  #: multiplicative uncertainty bound, eq. (22)-(23)

    def with_(self, **changes: ct.TransferFunction) -> Weights:
        return replace(self, **changes)

    def as_dict(self) -> dict[str, dict[str, list[float]]]:
        """Numerator/denominator coefficients, highest power first, for export."""
        out = {}
        for name in ("G_ref", "W_s", "W_u", "W_d", "W_n", "W_m"):
            tf = getattr(self, name)
            out[name] = {
                "num": [float(c) for c in tf.num[0][0]],
                "den": [float(c) for c in tf.den[0][0]],
            }
        return out


def paper_weights() -> Weights:
    """Exactly the weights the paper gives (Section 4 and eq. 23)."""
    s = _s()
    return Weights(
        G_ref=1 / (s + 1),
        W_s=0.01 * (s + 10) / (s + 0.001),
        W_u=10 * (s + 1) / (s + 10),
        W_d=0.1 * (s + 10) / (s + 1),
        W_n=0.01 * (s + 1) / (s + 100),
        W_m=((s + 2) / (s + 3)) ** 2,  # (23)
    )
