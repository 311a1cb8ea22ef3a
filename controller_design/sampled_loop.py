"""Certification of the sampled-data loop as it runs: the lifted multirate closed loop.

The loop, per gateway period ``dt`` (10 ms), in the order the simulator and the gateway run it:

1. the camera publishes, every ``N = camera_period / dt`` periods, the ``y_la`` it exposed
   ``L_c = camera_latency / dt`` periods earlier; the gateway holds it in between;
2. the controller (discrete, Tustin) turns ``e = -y_la,held`` into ``delta_C``: with the DDE's
   estimate outside ``+-y_L`` the reference is the constant border, so the loop is linear;
3. the actuator applies it ``L_a = actuator_latency / dt`` periods later, held over a period;
4. the full eq. (8) plant, ZOH-discretised at ``dt``, integrates one period.

The per-period map depends on whether the camera publishes, so the loop is ``N``-periodic; its
monodromy matrix ``Phi = M_{N-1} ... M_0`` (the map over one camera period) decides stability
(spectral radius < 1) and its eigenvalues ``z`` give the equivalent continuous poles
``s = ln(z) / (N dt)`` and their damping ``zeta = -Re(s) / |s|``.

Margins of this loop, at each plant:

* delay margin: the extra delay (any real value, not only whole periods) at the actuator that
  the lifted loop tolerates before it becomes unstable; a fractional delay ``f dt`` of a
  ZOH input splits the input matrix, ``x+ = Ad x + G1 u_k + G0 u_{k-1}``;
* gain margin: the factor on the controller gain at which the lifted loop becomes unstable;
* phase margin and crossover: from the loop's frequency response with the camera's
  sample-and-hold replaced by its mean response ``(1/N) sum_i z^-i`` (the part of the periodic
  loop that does not alias), the latencies as ``z^-(L_c + L_a)``. A phase margin is not defined
  exactly for a periodic loop; the delay and gain margins are, and they are exact here.

Design tool only: python-control and scipy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import control as ct
import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from vehicle_model.model import vehicle_road_model
from vehicle_model.params import VehicleParams

FloatArray = NDArray[np.float64]

#: the lane-keeping modes, below the vehicle's handling (yaw) modes [rad/s]
LANE_KEEPING_BAND_RAD_S = 3.0


@dataclass(frozen=True)
class LoopTiming:
    """The chain the loop is certified for. Defaults: the default chain of
    :mod:`vehicle_sim.sensors` (a test checks they agree)."""

    dt_s: float = 0.01
    camera_period_s: float = 0.04
    camera_latency_s: float = 0.08
    actuator_latency_s: float = 0.02

    def periods(self, value_s: float) -> int:
        n = round(value_s / self.dt_s)
        if abs(n * self.dt_s - value_s) > 1e-9:
            raise ValueError(f"{value_s} s is not a whole number of {self.dt_s} s periods")
        return n

    @property
    def camera_every(self) -> int:
        return self.periods(self.camera_period_s)

    def with_camera_latency(self, latency_s: float) -> LoopTiming:
        return LoopTiming(self.dt_s, self.camera_period_s, latency_s, self.actuator_latency_s)


def _zoh(A: FloatArray, B: FloatArray, h: float) -> tuple[FloatArray, FloatArray]:
    n = A.shape[0]
    M = np.zeros((n + B.shape[1], n + B.shape[1]))
    M[:n, :n] = A * h
    M[:n, n:] = B * h
    E = sla.expm(M)
    return E[:n, :n], E[:n, n:]


def plant_zoh(
    p: VehicleParams, dt_s: float, frac: float = 0.0
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Eq. (8) under a ZOH whose input is delayed by ``frac * dt`` (0 <= frac < 1).

    ``x+ = Ad x + G1 u_k + G0 u_{k-1}``, ``y = C x``.
    """
    mdl = vehicle_road_model(p)
    A, B = mdl.A, mdl.B
    Ad, _ = _zoh(A, B, dt_s)
    A1, G1 = _zoh(A, B, (1.0 - frac) * dt_s)
    _, Gf = _zoh(A, B, frac * dt_s)
    return Ad, G1, A1 @ Gf, mdl.C


@dataclass(frozen=True)
class DiscreteController:
    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray

    @classmethod
    def of(cls, K: ct.StateSpace) -> DiscreteController:
        mats = [np.atleast_2d(np.asarray(M, dtype=float)) for M in (K.A, K.B, K.C, K.D)]
        return cls(*mats)

    def ss(self, dt_s: float) -> ct.StateSpace:
        """The same controller as python-control's discrete system of sample time ``dt_s``."""
        return ct.ss(self.A, self.B, self.C, self.D, dt_s)


def monodromy(
    p: VehicleParams,
    K: DiscreteController,
    timing: LoopTiming,
    *,
    gain: float = 1.0,
    extra_delay_s: float = 0.0,
) -> FloatArray:
    """The closed loop's map over one camera period (see the module docstring)."""
    dt = timing.dt_s
    N = timing.camera_every
    Lc = timing.periods(timing.camera_latency_s)
    whole = int(np.floor(extra_delay_s / dt + 1e-12))
    frac = extra_delay_s / dt - whole
    La = timing.periods(timing.actuator_latency_s) + whole
    Ad, G1, G0, C = plant_zoh(p, dt, frac)
    nk = K.A.shape[0]
    # state: plant (4) | last applied input (1) | actuator pipe (La, oldest first)
    #        | camera line y(k-1)..y(k-Lc) (Lc) | held camera value (1) | controller (nk)
    i_u = 4
    i_pipe = 5
    i_line = i_pipe + La
    i_hold = i_line + Lc
    i_c = i_hold + 1
    n = i_c + nk

    def step(Z: FloatArray, publish: bool) -> FloatArray:
        out = np.zeros_like(Z)
        y_now = C @ Z[:4]
        if publish:
            held = Z[i_line + Lc - 1 : i_line + Lc] if Lc > 0 else y_now
        else:
            held = Z[i_hold : i_hold + 1]
        e = -held
        xc = Z[i_c:]
        dc = gain * (K.C @ xc + K.D @ e)
        out[i_c:] = K.A @ xc + K.B @ e
        if La > 0:
            applied = Z[i_pipe : i_pipe + 1]
            out[i_pipe : i_pipe + La - 1] = Z[i_pipe + 1 : i_pipe + La]
            out[i_pipe + La - 1 : i_pipe + La] = dc
        else:
            applied = dc
        out[:4] = Ad @ Z[:4] + G1 @ applied + G0 @ Z[i_u : i_u + 1]
        out[i_u : i_u + 1] = applied
        if Lc > 0:
            out[i_line + 1 : i_line + Lc] = Z[i_line : i_line + Lc - 1]
            out[i_line : i_line + 1] = y_now
        out[i_hold : i_hold + 1] = held
        return out

    M = np.eye(n)
    for j in range(N):
        M = step(M, j == 0)
    return M


def spectral_radius(M: FloatArray) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def stable(p: VehicleParams, K: DiscreteController, timing: LoopTiming, **kw: float) -> bool:
    return spectral_radius(monodromy(p, K, timing, **kw)) < 1.0


def _first_failure(ok: object, lo: float, step: float, hi: float, tol: float) -> float:
    """The smallest x in (lo, hi] where ``ok(x)`` fails (scan then bisect); ``hi`` if none."""
    assert callable(ok)
    x = lo
    while x < hi:
        nxt = min(x + step, hi)
        if not ok(nxt):
            a, b = x, nxt
            while b - a > tol:
                c = 0.5 * (a + b)
                if ok(c):
                    a = c
                else:
                    b = c
            return a
        x = nxt
    return hi


def delay_margin_s(
    p: VehicleParams, K: DiscreteController, timing: LoopTiming, limit_s: float = 1.0
) -> float:
    """Extra loop delay the lifted loop tolerates [s] (0 if it is unstable already)."""
    if not stable(p, K, timing):
        return 0.0
    return _first_failure(lambda d: stable(p, K, timing, extra_delay_s=d), 0.0, 0.02, limit_s, 1e-3)


def gain_margin_db(
    p: VehicleParams, K: DiscreteController, timing: LoopTiming, limit: float = 100.0
) -> float:
    """Upper gain margin of the lifted loop [dB] (0 if it is unstable already)."""
    if not stable(p, K, timing):
        return 0.0
    # scan and bisect in dB: 0.5 dB steps up to 20 log10(limit), then to 0.01 dB
    top = float(20.0 * np.log10(limit))
    return _first_failure(
        lambda db: stable(p, K, timing, gain=10.0 ** (db / 20.0)), 0.0, 0.5, top, 0.01
    )


@dataclass(frozen=True)
class Poles:
    s: NDArray[np.complex128]  #: equivalent continuous poles [rad/s]
    zeta: FloatArray

    @property
    def min_zeta(self) -> float:
        return float(np.min(self.zeta)) if self.zeta.size else 1.0

    @property
    def min_zeta_lane_keeping(self) -> float:
        low = np.abs(self.s) < LANE_KEEPING_BAND_RAD_S
        return float(np.min(self.zeta[low])) if low.any() else 1.0


def lifted_poles(p: VehicleParams, K: DiscreteController, timing: LoopTiming) -> Poles:
    """Equivalent continuous poles of the lifted loop; pure delays (z = 0) are left out."""
    z = np.linalg.eigvals(monodromy(p, K, timing))
    z = z[np.abs(z) > 1e-9].astype(complex)
    s = np.log(z) / (timing.camera_every * timing.dt_s)
    zeta = np.clip(-s.real / np.abs(s), -1.0, 1.0)
    return Poles(s=s, zeta=zeta)


def loop_frequency_response(
    p: VehicleParams, K_d: ct.StateSpace, timing: LoopTiming, omega: FloatArray
) -> NDArray[np.complex128]:
    """``L(e^{jw dt})`` with the camera's hold as its mean response (see the module docstring)."""
    dt = timing.dt_s
    mdl = vehicle_road_model(p)
    Gd = ct.sample_system(ct.ss(mdl.A, mdl.B, mdl.C, 0.0), dt, method="zoh")
    z = np.exp(1j * omega * dt)
    N = timing.camera_every
    hold = sum(z ** (-i) for i in range(N)) / N
    delay = z ** (
        -(timing.periods(timing.camera_latency_s) + timing.periods(timing.actuator_latency_s))
    )
    L = np.squeeze(Gd(z)) * np.squeeze(K_d(z)) * hold * delay
    return np.asarray(L, dtype=np.complex128)


def phase_margin(
    p: VehicleParams, K_d: ct.StateSpace, timing: LoopTiming, omega: FloatArray | None = None
) -> tuple[float, float]:
    """(phase margin [deg], crossover [rad/s]) at the lowest-margin gain crossover."""
    if omega is None:
        omega = np.logspace(-2, np.log10(np.pi / timing.camera_period_s), 3000)
    L = loop_frequency_response(p, K_d, timing, omega)
    mag = np.abs(L)
    cross = np.flatnonzero((mag[:-1] - 1.0) * (mag[1:] - 1.0) <= 0.0)
    if cross.size == 0:
        return 180.0, float("nan")
    best = (np.inf, float("nan"))
    for i in cross:
        # interpolate log|L| between the two grid points
        a, b = np.log(mag[i]), np.log(mag[i + 1])
        t = a / (a - b) if a != b else 0.0
        w = float(np.exp(np.log(omega[i]) + t * (np.log(omega[i + 1]) - np.log(omega[i]))))
        ph = np.angle(L[i] + t * (L[i + 1] - L[i]))
        pm = float(np.degrees(np.pi + ph))
        pm = (pm + 180.0) % 360.0 - 180.0
        if pm < best[0]:
            best = (pm, w)
    return best


@dataclass(frozen=True)
class CornerMargins:
    params: VehicleParams
    spectral_radius: float
    delay_margin_s: float
    gain_margin_db: float
    phase_margin_deg: float
    crossover_rad_s: float
    min_damping: float
    min_damping_lane_keeping: float
    #: the largest camera latency (on the dt grid) up to which the loop stays stable [s];
    #: -dt if it is unstable even without latency
    max_stable_camera_latency_s: float


def certify_plant(
    p: VehicleParams,
    K: DiscreteController,
    timing: LoopTiming,
    latency_max_s: float,
) -> CornerMargins:
    """Every figure of one plant (one corner at one speed) with this controller (plain
    arrays, so that a pool's worker process can be sent both)."""
    rho = spectral_radius(monodromy(p, K, timing))
    poles = lifted_poles(p, K, timing)
    pm, wc = phase_margin(p, K.ss(timing.dt_s), timing)
    max_ok = -timing.dt_s
    for k in range(round(latency_max_s / timing.dt_s) + 1):
        if not stable(p, K, timing.with_camera_latency(k * timing.dt_s)):
            break
        max_ok = k * timing.dt_s
    return CornerMargins(
        params=p,
        spectral_radius=rho,
        delay_margin_s=delay_margin_s(p, K, timing),
        gain_margin_db=gain_margin_db(p, K, timing),
        phase_margin_deg=pm,
        crossover_rad_s=wc,
        min_damping=poles.min_zeta,
        min_damping_lane_keeping=poles.min_zeta_lane_keeping,
        max_stable_camera_latency_s=max_ok,
    )


def worst(results: Sequence[CornerMargins], key: str) -> CornerMargins:
    return min(results, key=lambda r: float(getattr(r, key)))
