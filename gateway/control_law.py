"""The road-departure avoidance control law, written once.

The same object runs in the offline simulator, the batch Monte-Carlo and the real-time
gateway. It takes numbers in and gives numbers out: no I/O, no clock, no globals. It works on
a scalar (one vehicle) or on numpy arrays of ``N`` vehicles, and ``step`` allocates no new
arrays for the batch (all work goes into buffers made at construction).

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

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from numpy.typing import NDArray

from gateway.controller import ControllerBank
from rda_base.errors import ConfigError
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_model.reduced import understeer_gradient

FloatArray = NDArray[np.float64]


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
    """

    def __init__(self, bank: ControllerBank, config: LawConfig, n: int | None = None) -> None:
        self.bank = bank
        self.config = config
        self.dt_s = bank.dt_s
        self.scalar = n is None
        self.n = 1 if n is None else int(n)
        N = self.n
        order = max(b.order for b in bank.bands)
        # Bank matrices padded to a common order, stacked on a leading band axis.
        nb = len(bank.bands)
        self._Ab = np.zeros((nb, order, order))
        self._Bb = np.zeros((nb, order))
        self._Cb = np.zeros((nb, order))
        self._Db = np.zeros(nb)
        for i, b in enumerate(bank.bands):
            k = b.order
            self._Ab[i, :k, :k] = b.discrete.A
            self._Bb[i, :k] = b.discrete.B[:, 0]
            self._Cb[i, :k] = b.discrete.C[0, :]
            self._Db[i] = b.discrete.D[0, 0]
        self._edges = bank.edges_mps[:-1].copy()
        # Per-vehicle controller: matrices of its current band, and its state.
        self.band = np.zeros(N, dtype=np.intp)
        self._A = np.empty((N, order, order))
        self._B = np.empty((N, order))
        self._C = np.empty((N, order))
        self._D = np.empty(N)
        self.x = np.zeros((N, order))
        self._ax = np.empty((N, order))
        self._cx = np.empty((N, order))
        # G_hat states [y, psi-like] for G_hat*delta_C (proposed) or G_hat*delta_d (direct).
        self.xg = np.zeros((N, 2))
        self._g1 = np.empty(N)
        self._g2 = np.empty(N)
        self._tmp = np.empty(N)
        # History of the estimator output G_hat*delta (xg[:, 0]), a ring over the last H samples
        # (the same write position for every vehicle), to align it with the camera's sample.
        H = round(config.max_camera_age_s / self.dt_s) + 1
        self._H = H
        self._hist = np.zeros((N, H))
        self._hist_flat = self._hist.reshape(-1)  # a view: np.take reads it in place
        self._row0 = np.arange(N, dtype=np.intp) * H
        self._pos = 0
        self._lag = np.empty(N)
        self._idx = np.empty(N, dtype=np.intp)
        self._aligned = np.empty(N)
        self._age = np.empty(N)
        # Inputs and outputs.
        self._y_la = np.empty(N)
        self._dd = np.empty(N)
        self._dap = np.empty(N)
        self._u = np.empty(N)
        self.y_la_desired_est_m = np.zeros(N)
        self.y_d_m = np.zeros(N)
        self.error_m = np.zeros(N)
        self.delta_C_rad = np.zeros(N)
        self._last_speed = np.full(N, np.nan)
        self._speed_changed = np.empty(N, dtype=bool)
        self._band_initialised = False
        self._direct_pending = np.ones(N, dtype=bool)  #: direct: start from the next camera
        p = config.calibration
        self._kus = understeer_gradient(p)
        self._l = p.l
        self._lead_num = p.x_la + p.b
        self._mr_over_cr = p.m * p.a / p.l / p.Cr if config.estimator_mass_term else 0.0

    def reset(self, which: NDArray[np.bool_] | None = None) -> None:
        """Return vehicles to rest: zero controller and estimator states (every vehicle, or
        those where ``which`` is True). A vehicle's history of ``G_hat delta`` is zeroed too, so
        it is at rest whatever the ring's write position."""
        if which is None:
            self.x.fill(0.0)
            self.xg.fill(0.0)
            self._hist.fill(0.0)
            self._pos = 0
            self.delta_C_rad.fill(0.0)
            self.y_la_desired_est_m.fill(0.0)
            self._last_speed.fill(np.nan)
            self._band_initialised = False
            self._direct_pending.fill(True)
            return
        if not which.any():
            return
        self.x[which] = 0.0
        self.xg[which] = 0.0
        self._hist[which] = 0.0
        self.delta_C_rad[which] = 0.0
        self.y_la_desired_est_m[which] = 0.0
        self._last_speed[which] = np.nan  # re-derive G_hat and re-check the band there
        self._direct_pending[which] = True

    # ------------------------------------------------------------------ helpers
    def _on_speed(self, speed: FloatArray) -> None:
        """Re-derive what depends on the measured speed, only when it changed."""
        if self._band_initialised:
            np.not_equal(speed, self._last_speed, out=self._speed_changed)
            if not self._speed_changed.any():
                return
        self._last_speed[...] = speed
        self._ghat_coefficients(speed)
        self._schedule(speed)

    def _schedule(self, speed: FloatArray) -> None:
        """Pick each vehicle's band. A vehicle changes band only while its controller is at
        rest (state exactly zero), so switching never bumps the correction."""
        want = np.searchsorted(self._edges, speed, side="right")
        if not self._band_initialised:
            change = np.ones(self.n, dtype=bool)
            self._band_initialised = True
        else:
            # Keep re-checking next step while a vehicle waits to switch.
            change = (want != self.band) & ~self.x.any(axis=1)
            if np.any((want != self.band) & ~change):
                self._last_speed.fill(np.nan)
            if not change.any():
                return
        idx = np.flatnonzero(change)
        self.band[idx] = want[idx]
        self._A[idx] = self._Ab[want[idx]]
        self._B[idx] = self._Bb[want[idx]]
        self._C[idx] = self._Cb[want[idx]]
        self._D[idx] = self._Db[want[idx]]

    def _ghat_coefficients(self, speed: FloatArray) -> None:
        """ZOH discretisation of eq. (20) at each vehicle's speed, in closed form.

        ``A_hat = [[0, u], [0, 0]]`` gives ``Ad = [[1, u dt], [0, 1]]`` and
        ``Bd = [b1 dt + u b2 dt^2 / 2, b2 dt]`` with ``b1 = lead f0``, ``b2 = f0 / u``.
        """
        dt = self.dt_s
        f0, lead = self._g1, self._g2
        np.square(speed, out=f0)
        np.divide(self._l, f0, out=f0)
        f0 += self._kus
        np.divide(1.0, f0, out=f0)  # f0 = 1 / (l/u^2 + K_us)        (21)
        np.divide(self._lead_num, speed, out=lead)
        np.multiply(speed, self._mr_over_cr, out=self._tmp)
        lead -= self._tmp  # (x_la + b)/u - m_r u / Cr            (20)
        # b1 dt + u b2 dt^2/2 = f0 dt (lead + dt/2);  b2 dt = f0 dt / u
        lead += 0.5 * dt
        lead *= f0
        lead *= dt  # -> first Bd entry
        np.divide(f0, speed, out=f0)
        f0 *= dt  # -> second Bd entry

    def _ghat_advance(self, speed: FloatArray, u: FloatArray) -> None:
        """x <- Ad x + Bd u for the G_hat states."""
        bd1, bd2 = self._g2, self._g1
        np.multiply(speed, self.xg[:, 1], out=self._tmp)
        self._tmp *= self.dt_s
        self.xg[:, 0] += self._tmp
        np.multiply(bd1, u, out=self._tmp)
        self.xg[:, 0] += self._tmp
        np.multiply(bd2, u, out=self._tmp)
        self.xg[:, 1] += self._tmp

    def _record_and_align(self, age: FloatArray) -> FloatArray:
        """Store this sample's ``xg[:, 0]`` and return its value ``round(age/dt)`` samples ago."""
        H = self._H
        self._pos = (self._pos + 1) % H
        pos = self._pos
        self._hist[:, pos] = self.xg[:, 0]
        lag = self._lag
        np.multiply(age, 1.0 / self.dt_s, out=lag)
        np.rint(lag, out=lag)
        np.clip(lag, 0.0, H - 1.0, out=lag)
        np.subtract(pos + H, lag, out=lag)  # >= 1: no negative modulo
        np.fmod(lag, H, out=lag)
        np.copyto(self._idx, lag, casting="unsafe")
        self._idx += self._row0
        np.take(self._hist_flat, self._idx, out=self._aligned, mode="clip")  # no buffer
        return self._aligned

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
        y, dd, dap, u = self._y_la, self._dd, self._dap, self._u
        y[...] = y_la_m
        dd[...] = delta_driver_rad
        dap[...] = delta_applied_rad
        u[...] = speed_mps
        self._age[...] = camera_age_s
        method = self.config.method
        out = self.delta_C_rad
        if method is Method.NONE:
            out.fill(0.0)
            self.y_la_desired_est_m[...] = y
            return self._result(out)
        self._on_speed(u)
        est = self.y_la_desired_est_m
        if method is Method.PROPOSED:
            self._ghat_advance(u, dap)  # G_hat delta_C up to this sample
            # (15), with G_hat delta_C at the camera's exposure instant
            np.subtract(y, self._record_and_align(self._age), out=est)
        elif method is Method.DIRECT:
            pending = self._direct_pending
            if pending.any():  # open loop from the first camera sample
                self.xg[pending, 0] = y[pending]
                self._hist[pending] = y[pending, None]
                pending.fill(False)
            # y_la_d_hat = G_hat delta_d (Fig. 4), at the camera's exposure instant
            est[...] = self._record_and_align(self._age)
            self._ghat_advance(u, dd)  # D = 0: this sample's delta_d acts from now on
        else:  # INDIRECT (Fig. 3)
            est[...] = y
        yL = self.config.y_L_m
        # (14), (16): eta*y + lambda == sat(y); maximum/minimum is np.clip without its
        # Python wrapper (1.8 us of 3.6 us at n = 1), the same values bit for bit
        np.minimum(np.maximum(est, -yL, out=self.y_d_m), yL, out=self.y_d_m)
        e = self.error_m
        np.subtract(self.y_d_m, y, out=e)
        # delta_C = C x + D e ;  x <- A x + B e                         (13)
        np.multiply(self._C, self.x, out=self._cx)
        np.add.reduce(self._cx, axis=1, out=out)  # np.sum's own reduction, 1.7 us less
        np.multiply(self._D, e, out=self._tmp)
        out += self._tmp
        np.matmul(self._A, self.x[:, :, None], out=self._ax[:, :, None])
        np.multiply(self._B, e[:, None], out=self._cx)
        np.add(self._ax, self._cx, out=self.x)
        return self._result(out)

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
        self._tmp[...] = output_rad
        self._tmp -= self.delta_C_rad  # delta_out - delta_C
        if not self._tmp.any():
            return
        if not self.config.anti_windup:  # for comparisons only: the state keeps the request
            self.delta_C_rad[...] = output_rad
            return
        np.divide(self._tmp, self._D, out=self._tmp, where=self._D != 0.0)
        self._tmp[self._D == 0.0] = 0.0
        self.x += self._B * self._tmp[:, None]
        self.delta_C_rad[...] = output_rad

    def _result(self, out: FloatArray) -> float | FloatArray:
        return float(out[0]) if self.scalar else out
