"""The road-departure avoidance control law, written once.

The same object runs in the offline simulator, the batch Monte-Carlo and the real-time
gateway. It takes numbers in and gives numbers out: no I/O, no clock, no globals. It works on
plain floats (one vehicle) or on numpy arrays of ``N`` vehicles: the equations below are written
once, with Python's operators, and the few operations operators cannot say for both (a
saturation, a per-vehicle choice, a ring of past samples) come from :mod:`gateway.law_ops`. The
two evaluate the same IEEE operations in the same order, so vehicle ``i`` of a batch is bit for
bit the single run, and one vehicle pays float arithmetic, not numpy's per-call cost.

Per step, with the sample time ``dt`` of the controller bank:

* ``proposed`` (Fig. 5, the Driver Decision Estimator)::

      y_la_d_hat = y_la - G_hat delta_C                     (15)
      y_d        = eta y_la_d_hat + lambda = sat(y_la_d_hat)  (14), (16)

* ``direct`` (Fig. 4): ``y_la_d_hat = G_hat delta_d``, ``y_d = sat(y_la_d_hat)``.
* ``indirect`` (Fig. 3): ``y_d = sat(y_la)``.
* ``none``: ``delta_C = 0``.

and then ``delta_C = G_C (y_d - y_la)`` (13). ``G_hat`` is the nominal reduced model of
eq. (20) at the measured speed, discretised with a zero-order hold (exact for the
piecewise-constant ``delta_C``). ``G_C`` is the band controller for the measured speed.

Time alignment with the camera. The camera's ``y_la`` is ``camera_age_s`` old when the law gets
it (exposure to bus, plus the time it has been held; the gateway reads the first part from the
CameraLane frame). Eq. (15) compares it with ``G_hat delta_C`` *at the exposure instant*, taken
from a short history of the estimator's output, ``d = round(camera_age_s / dt)`` samples back;
so does ``direct`` with ``G_hat delta_d``. Without this, a delayed camera would be compared with
a correction it cannot show yet, and the DDE would report a phantom "unsafe" driver path. Ages
beyond ``LawConfig.max_camera_age_s`` use the oldest sample kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, cast

import numpy as np
from numpy.typing import NDArray

from gateway.controller import ControllerBank
from gateway.law_ops import MANY, ONE
from rda_base.errors import ConfigError
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_model.reduced import understeer_gradient

FloatArray = NDArray[np.float64]
#: a value of the law: a float for one vehicle, an array of ``n`` for a batch
Value = float | FloatArray


class Method(StrEnum):
    PROPOSED = "proposed"
    DIRECT = "direct"
    INDIRECT = "indirect"
    NONE = "none"


@dataclass(frozen=True)
class LawConfig:
    method: Method = Method.PROPOSED
    y_L_m: float = HIGHWAY.safe_limit_m  #: half-width of the safe region for y_la
    calibration: VehicleParams = NOMINAL  #: the ECU's nominal car, for G_hat
    #: keep ``m_r u / Cr`` in f1 (eq. 20)? The paper drops it, eq. (21), and so do we by default
    estimator_mass_term: bool = False
    #: how far back the estimator's history reaches, to align it with the camera sample [s]
    max_camera_age_s: float = 0.5
    #: condition the controller's state on the limited output (:meth:`ControlLaw.limit_to`)
    anti_windup: bool = True

    def __post_init__(self) -> None:
        if not self.y_L_m > 0:
            raise ConfigError(f"safe limit y_L must be > 0 m, got {self.y_L_m}")
        if not 0 <= self.max_camera_age_s <= 5.0:
            raise ConfigError(f"max_camera_age_s must be in [0, 5] s, got {self.max_camera_age_s}")


class ControlLaw:
    """One step of the RDA law for ``n`` vehicles (``n=None``: one vehicle, float results).

    Parameters
    ----------
    bank
        The discrete controllers, scheduled on speed.
    config
        Method, safe limit ``y_L`` and the nominal parameters the estimator uses.
    n
        Number of vehicles for batch use, or None for a scalar law.

    The law's values (outputs, states) are floats for one vehicle and arrays of ``n`` for a
    batch: ``delta_C_rad``, ``y_la_desired_est_m``, ``y_d_m``, ``error_m``, ``band``; the
    controller's state is :attr:`state`.
    """

    def __init__(self, bank: ControllerBank, config: LawConfig, n: int | None = None) -> None:
        self.bank = bank
        self.config = config
        self.dt_s = bank.dt_s
        self.scalar = n is None
        self.n = 1 if n is None else int(n)
        self._ops = ONE if n is None else MANY
        order = max(b.order for b in bank.bands)
        self.order = order
        # Each band's matrices, padded to a common order, entry by entry: A[i][j] is that
        # entry in every band (a tuple for one vehicle, indexed by the band; an array for many,
        # indexed by each vehicle's band).
        nb = len(bank.bands)
        Ab, Bb, Cb, Db = (
            np.zeros((nb, order, order)),
            np.zeros((nb, order)),
            np.zeros((nb, order)),
            np.zeros(nb),
        )
        for i, b in enumerate(bank.bands):
            k = b.order
            Ab[i, :k, :k] = b.discrete.A
            Bb[i, :k] = b.discrete.B[:, 0]
            Cb[i, :k] = b.discrete.C[0, :]
            Db[i] = b.discrete.D[0, 0]
        by_band = (lambda v: tuple(float(x) for x in v)) if self.scalar else np.array
        self._Ab = [[by_band(Ab[:, i, j]) for j in range(order)] for i in range(order)]
        self._Bb = [by_band(Bb[:, i]) for i in range(order)]
        self._Cb = [by_band(Cb[:, j]) for j in range(order)]
        self._Db = by_band(Db)
        edges = bank.edges_mps[:-1]
        self._edges = [float(e) for e in edges] if self.scalar else edges.copy()
        H = round(config.max_camera_age_s / self.dt_s) + 1
        self._H = H
        self._inv_dt = 1.0 / self.dt_s
        p = config.calibration
        self._kus = understeer_gradient(p)
        self._l = p.l
        self._lead_num = p.x_la + p.b
        self._mr_over_cr = p.m * p.a / p.l / p.Cr if config.estimator_mass_term else 0.0
        # Each vehicle's band and its matrices (chosen at the first step), G_hat's input gains.
        band: Any = 0 if self.scalar else np.zeros(self.n, dtype=np.intp)
        self.band = band
        self._A = [[self._Ab[i][j][band] for j in range(order)] for i in range(order)]
        self._B = [self._Bb[i][band] for i in range(order)]
        self._C = [self._Cb[j][band] for j in range(order)]
        self._D = self._Db[band]
        self._bd1 = self._bd2 = self._ops.full(math.nan, self.n)
        self.reset()

    @property
    def state(self) -> FloatArray:
        """The controller states, as an array ``(n, order)`` (a copy)."""
        return np.stack([np.broadcast_to(v, (self.n,)) for v in self.x], axis=1).astype(float)

    @property
    def estimator_state(self) -> FloatArray:
        """``G_hat``'s states ``[y, psi-like]``, as an array ``(n, 2)`` (a copy)."""
        return np.stack([np.broadcast_to(v, (self.n,)) for v in self.xg], axis=1).astype(float)

    @property
    def ghat_input_gains(self) -> tuple[float | FloatArray, float | FloatArray]:
        """``Bd`` of ``G_hat`` (ZOH of eq. 20) at the last speed."""
        return self._bd1, self._bd2

    @property
    def feedthrough(self) -> float | FloatArray:
        """``D`` of each vehicle's band controller."""
        return cast(Value, self._D)

    def reset(self, which: NDArray[np.bool_] | None = None) -> None:
        """Return vehicles to rest: zero controller and estimator states (every vehicle, or
        those where ``which`` is True). A vehicle's history of ``G_hat delta`` is zeroed too, so
        it is at rest whatever the ring's write position."""
        ops, n, order = self._ops, self.n, self.order
        if which is None:
            self.x = [ops.full(0.0, n) for _ in range(order)]
            self.xg = [ops.full(0.0, n), ops.full(0.0, n)]  # G_hat states [y, psi-like]
            # History of G_hat*delta (xg[0]), a ring over the last H samples (the same write
            # position for every vehicle), to align it with the camera's sample.
            self._hist = ops.ring(self._H, n)
            self._pos = 0
            # one array each: a caller may write into an output (rda.batch keeps an estimate)
            self.delta_C_rad = ops.full(0.0, n)
            self.y_la_desired_est_m = ops.full(0.0, n)
            self.y_d_m = ops.full(0.0, n)
            self.error_m = ops.full(0.0, n)
            self._last_speed = ops.full(math.nan, n)
            self._band_initialised = False
            self._direct_pending = ops.full(True, n)  # a bool array for many
            return
        # a subset: only a batch has one
        if not which.any():
            return
        self.x = [np.where(which, 0.0, v) for v in self.x]
        self.xg = [np.where(which, 0.0, v) for v in self.xg]
        self._hist[:, which] = 0.0
        self.delta_C_rad = np.where(which, 0.0, self.delta_C_rad)
        self.y_la_desired_est_m = np.where(which, 0.0, self.y_la_desired_est_m)
        self._last_speed = np.where(which, np.nan, self._last_speed)  # re-derive G_hat, band
        self._direct_pending = self._direct_pending | which

    # ------------------------------------------------------------------ helpers
    def _on_speed(self, speed: Any) -> None:
        """Re-derive what depends on the measured speed, only when it changed."""
        if self._band_initialised and not self._ops.any(self._ops.differs(speed, self._last_speed)):
            return
        self._last_speed = speed
        self._ghat_coefficients(speed)
        self._schedule(speed)

    def _schedule(self, speed: Any) -> None:
        """Pick each vehicle's band. A vehicle changes band only while its controller is at
        rest (state exactly zero), so switching never bumps the correction."""
        ops = self._ops
        want = ops.band_of(self._edges, speed)
        if not self._band_initialised:
            change: Any = True
            self._band_initialised = True
        else:
            differs = ops.differs(want, self.band)
            change = differs & ops.at_rest(self.x)
            if ops.any(ops.differs(differs, change)):  # some wait to switch: re-check next step
                self._last_speed = ops.full(math.nan, self.n)
            if not ops.any(change):
                return
        order, sel = self.order, ops.select
        self.band = sel(change, want, self.band)
        self._A = [
            [sel(change, self._Ab[i][j][want], self._A[i][j]) for j in range(order)]
            for i in range(order)
        ]
        self._B = [sel(change, self._Bb[i][want], self._B[i]) for i in range(order)]
        self._C = [sel(change, self._Cb[j][want], self._C[j]) for j in range(order)]
        self._D = sel(change, self._Db[want], self._D)

    def _ghat_coefficients(self, u: Any) -> None:
        """ZOH discretisation of eq. (20) at each vehicle's speed, in closed form.

        ``A_hat = [[0, u], [0, 0]]`` gives ``Ad = [[1, u dt], [0, 1]]`` and
        ``Bd = [b1 dt + u b2 dt^2 / 2, b2 dt]`` with ``b1 = lead f0``, ``b2 = f0 / u``.
        """
        dt = self.dt_s
        try:
            f0 = 1.0 / (self._l / (u * u) + self._kus)  # 1 / (l/u^2 + K_us)        (21)
            lead = self._lead_num / u - self._mr_over_cr * u  # (x_la + b)/u - m_r u / Cr  (20)
            # b1 dt + u b2 dt^2/2 = f0 dt (lead + dt/2);  b2 dt = f0 dt / u
            self._bd1 = (lead + 0.5 * dt) * f0 * dt
            self._bd2 = f0 / u * dt
        except ZeroDivisionError:  # one vehicle at standstill: NaN, as numpy gives a batch
            self._bd1 = self._bd2 = math.nan

    def _ghat_advance(self, u: Any, v: Any) -> None:
        """x <- Ad x + Bd v for the G_hat states."""
        y, psi = self.xg
        self.xg = [y + u * psi * self.dt_s + self._bd1 * v, psi + self._bd2 * v]

    def _record_and_align(self, age: Any) -> Any:
        """Store this sample's ``xg[0]`` and return its value ``round(age/dt)`` samples ago."""
        H = self._H
        self._pos = pos = (self._pos + 1) % H
        self._hist[pos] = self.xg[0]
        lag = self._ops.lag(age, self._inv_dt, H - 1)
        return self._ops.ring_read(self._hist, (pos + H - lag) % H)

    # --------------------------------------------------------------------- step
    def step(
        self,
        y_la_m: float | FloatArray,
        delta_driver_rad: float | FloatArray,
        delta_applied_rad: float | FloatArray,
        speed_mps: float | FloatArray,
        camera_age_s: float | FloatArray = 0.0,
    ) -> float | FloatArray:
        """Advance one sample and return the correction ``delta_C`` [rad] to apply now.

        Parameters
        ----------
        y_la_m
            Camera look-ahead offset ``y_la`` at this sample [m].
        delta_driver_rad
            Driver's front-wheel angle ``delta_d`` at this sample [rad].
        delta_applied_rad
            The correction actually applied by the actuator over the *previous* sample
            period [rad]; the DDE's ``G_hat delta_C`` (eq. 15) integrates this.
        speed_mps
            Measured speed [m/s]; schedules ``G_hat`` and ``G_C``.
        camera_age_s
            Age of ``y_la_m`` [s]: the camera's exposure-to-bus latency plus the time it has been
            held. The estimate of eq. (15) (and ``direct``'s) is taken at the exposure instant.
        """
        ops, n = self._ops, self.n
        y = ops.value(y_la_m, n)
        method = self.config.method
        if method is Method.NONE:
            self.y_la_desired_est_m = y
            self.delta_C_rad = ops.full(0.0, n)
            return cast(Value, self.delta_C_rad)
        u = ops.value(speed_mps, n)
        age = ops.value(camera_age_s, n)
        self._on_speed(u)
        if method is Method.PROPOSED:
            self._ghat_advance(u, ops.value(delta_applied_rad, n))  # G_hat delta_C up to now
            # (15), with G_hat delta_C at the camera's exposure instant
            est = y - self._record_and_align(age)
        elif method is Method.DIRECT:
            pending = self._direct_pending
            if ops.any(pending):  # open loop from the first camera sample
                self.xg[0] = ops.select(pending, y, self.xg[0])
                self._hist = ops.ring_fill(self._hist, pending, y)
                self._direct_pending = ops.full(False, n)
            # y_la_d_hat = G_hat delta_d (Fig. 4), at the camera's exposure instant
            est = self._record_and_align(age)
            self._ghat_advance(u, ops.value(delta_driver_rad, n))  # D = 0: acts from now on
        else:  # INDIRECT (Fig. 3)
            est = y
        self.y_la_desired_est_m = est
        # (14), (16): eta*y + lambda == sat(y)
        self.y_d_m = y_d = ops.sat(est, self.config.y_L_m)
        self.error_m = e = y_d - y
        # delta_C = C x + D e ;  x <- A x + B e                         (13)
        x, A, C = self.x, self._A, self._C
        out = self._D * e
        for j, xj in enumerate(x):
            out = out + C[j] * xj
        new_x = []
        for i, Ai in enumerate(A):
            acc = self._B[i] * e
            for j, xj in enumerate(x):
                acc = acc + Ai[j] * xj
            new_x.append(acc)
        self.x = new_x
        self.delta_C_rad = out
        return cast(Value, out)

    def limit_to(self, output_rad: float | FloatArray) -> None:
        """Anti-windup: make the last step's controller state consistent with the output that
        was actually sent, when a limiter changed the request (the limits of
        :mod:`gateway.limits`, or the fade of the mode machine).

        The conditioning technique of Hanus et al. (1987): the state moves as if the error had
        been the *realisable* one that gives exactly the limited output,
        ``e_r = e + (delta_out - delta_C) / D``, i.e. ``x <- x + B (delta_out - delta_C) / D``
        after the step of (13). The controller then never stores an output it could not give,
        so leaving saturation causes no kick. Every band controller has a direct feedthrough
        ``D != 0`` (a band with ``D == 0`` keeps its state: it cannot be conditioned this way).
        Call it after :meth:`step`, before the next one; a vehicle whose output equals its
        request is left unchanged (bit for bit).
        """
        ops = self._ops
        out = ops.value(output_rad, self.n)
        gap = out - self.delta_C_rad  # delta_out - delta_C
        if not ops.any(gap):
            return
        if self.config.anti_windup:  # without: for comparisons only, the state keeps the request
            r = ops.divide_or_zero(gap, self._D)
            # where r is 0 (unlimited, or D == 0) the state is unchanged: x + B*0 == x
            self.x = [xi + Bi * r for xi, Bi in zip(self.x, self._B, strict=True)]
        self.delta_C_rad = out
