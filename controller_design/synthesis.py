"""The H-infinity synthesis of Fig. 8, written out as a named interconnection.

Signals (all SI):

====================  ============================================================
``y_d``               reference: the desired look-ahead offset [m] (exogenous)
``d``                 driver steering disturbance, before ``W_d`` (exogenous)
``n``                 camera noise, before ``W_n`` (exogenous)
``w_rs``              robust-stability test input at the plant output (optional)
``delta_C``           the controller's correction angle [rad] (control input)
``delta``             total front-wheel angle ``delta_C + W_d d`` [rad]
``y_la``              look-ahead offset of the design model ``G_hat`` [m]
``z_s``               ``W_s (G_ref y_d - y_la)``: weighted model-matching error
``z_u``               ``W_u delta_C``: weighted actuator effort
``z_rs``              ``rho W_m y_la``-channel, present only with ``rs_weight``
``e``                 ``y_d - (y_la + W_n n + w_rs)``: what the controller sees
====================  ============================================================

A lower bound worth knowing: ``G_hat`` has two integrators, so any stabilising controller
gives ``T(0) = 1`` and the driver-to-actuator channel ``z_u / d = -W_u T W_d`` has gain
``|W_u(0) W_d(0)|`` at DC. With the paper's weights that is exactly 1, so ``gamma >= 1`` for
this interconnection: the paper's ``gamma < 1`` is not reachable with these weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import control as ct
import numpy as np

from controller_design.weights import Weights

_EXOGENOUS = ["y_d", "d", "n"]


@dataclass(frozen=True)
class Synthesis:
    K: ct.StateSpace  #: controller, input e [m], output delta_C [rad]
    gamma: float  #: achieved closed-loop H-infinity norm
    P: ct.StateSpace  #: the generalised plant used


def generalized_plant(
    G_hat: ct.StateSpace, w: Weights, rs_weight: float | None = None
) -> ct.StateSpace:
    """Fig. 8 as a python-control interconnection with named signals.

    With ``rs_weight = rho`` an extra channel ``w_rs -> z_rs = rho W_m y_la`` is added, so the
    closed loop contains ``rho W_m T`` and ``gamma < 1`` would certify robust stability too.
    """
    blocks = [
        ct.ss(G_hat, inputs="delta", outputs="y_la", name="G_hat"),
        ct.tf2ss(w.W_d, inputs="d", outputs="d_w", name="W_d"),
        ct.tf2ss(w.W_n, inputs="n", outputs="n_w", name="W_n"),
        ct.tf2ss(w.G_ref, inputs="y_d", outputs="y_ref", name="G_ref"),
        ct.tf2ss(w.W_s, inputs="err_ref", outputs="z_s", name="W_s"),
        ct.tf2ss(w.W_u, inputs="delta_C", outputs="z_u", name="W_u"),
        ct.summing_junction(["delta_C", "d_w"], "delta", name="plant_input"),
        ct.summing_junction(["y_ref", "-y_la"], "err_ref", name="model_matching"),
    ]
    inputs = list(_EXOGENOUS)
    outputs = ["z_s", "z_u"]
    if rs_weight is None:
        blocks.append(ct.summing_junction(["y_d", "-y_la", "-n_w"], "e", name="camera"))
    else:
        blocks.append(ct.tf2ss(rs_weight * w.W_m, inputs="y_la", outputs="z_rs", name="W_m"))
        blocks.append(ct.summing_junction(["y_d", "-y_la", "-n_w", "-w_rs"], "e", name="camera"))
        inputs.append("w_rs")
        outputs.append("z_rs")
    P = ct.interconnect(
        blocks,
        inputs=[*inputs, "delta_C"],
        outputs=[*outputs, "e"],
        check_unused=False,
    )
    return ct.minreal(ct.ss(P), verbose=False)


def synthesize(G_hat: ct.StateSpace, w: Weights, rs_weight: float | None = None) -> Synthesis:
    """Solve the H-infinity problem with python-control's ``hinfsyn`` (needs slycot)."""
    P = generalized_plant(G_hat, w, rs_weight)
    K, _, gamma, _ = ct.hinfsyn(P, 1, 1)
    return Synthesis(K=ct.ss(K), gamma=float(gamma), P=P)


def sensitivity_peaks(
    G_hat: ct.StateSpace, K: ct.StateSpace, W_m: ct.TransferFunction, omega: np.ndarray
) -> tuple[float, float]:
    """``max |W_m T(jw)|`` (robust stability, must be < 1) and ``max |T(jw)|``."""
    L = G_hat * K
    T = ct.feedback(L, 1)
    t = np.abs(np.squeeze(T(1j * omega)))
    wm = np.abs(np.squeeze(W_m(1j * omega)))
    return float(np.max(wm * t)), float(np.max(t))
