"""The default controller: a speed-scheduled lead-lag, designed for the loop as it runs.

Why not H-infinity (the ``hinf-2026`` variant, packaged before issue 8): that design assumed a
``y_la`` every 10 ms. With the real chain (a 25 Hz camera held between frames, 50-100 ms of
camera latency, 20 ms of actuator latency) its ~14 rad/s crossover leaves a delay margin of
24-48 ms, and a 60 ms camera puts it into a limit cycle on the actuator's saturation.

What the loop needs is set by the delay, not by a weighted performance level:

* the reduced model ``G_hat = (f1 s + f0) / s^2`` (eq. 21) already has a -1 slope above
  ``f0/f1 = u/(x_la + b)`` (~0.5 rad/s): a gain alone gives a crossover with ~75 deg of plant
  phase. The whole chain (camera 80 ms + hold ~15 ms + actuator 20 ms + ZOH 5 ms) costs
  ``w tau`` on top; with the extra 150 ms of delay margin asked for, ``w_c (0.12 + 0.15) < ~1.2``;
* Table 1 moves the loop gain by up to 5x at 35 m/s (``K_us`` from 0.001 to 0.014): the
  crossover of the stiffest-steering corner (Cf 100 000, Cr 80 000) is ~2.5x the nominal one,
  of the most understeering one (Cf 50 000, Cr 160 000, m 1500) ~0.4x. The high corner sets
  the delay margin and damping; the low one must still catch the car in fig9;
* so the phase is needed where the *stiffest-steering* corners cross over, not at the nominal
  crossover: the lead (zero at ``2 w_c``, pole at ``8 w_c``, centred at ``4 w_c``) adds its
  phase at 2.5-4 rad/s, and costs little gain at the nominal crossover (the zero is above it).
  Its high-frequency gain (4x) near the yaw mode (5-9 rad/s) is what limits it: a loop that sees
  only a delayed camera can take damping away from that mode (checked: >= 0.3).

So, per 5 m/s speed band (the gateway schedules on the measured speed, as before), the
controller is ``K(s) = k (s/w_z + 1) / (s/w_p + 1)`` with ``w_z = c w_c/sqrt(r)``,
``w_p = c w_c sqrt(r)`` (``c = 4``, ``r = 4``), and ``k`` putting the nominal reduced model's
crossover at the band centre at ``w_c``. ``w_c`` falls with speed (the spread of Table 1's
gains grows with speed): 2.5, 2.0, 1.65 and 1.45 rad/s. A probe over crossovers of 1.2-3 rad/s,
lead placements from ``w_c`` to ``5 w_c`` and ratios 1.5-6 (and low-pass or lag terms, which
cost damping) found these the best compromise of phase margin and damping at the high-gain
corners against fig9's excursion at the low-gain ones; ``rda design`` reports every figure, at
every corner and speed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct

from vehicle_model.params import NOMINAL
from vehicle_model.reduced import reduced_model


@dataclass(frozen=True)
class LeadLagBand:
    u_lo_mps: float
    u_hi_mps: float
    crossover_rad_s: float  #: of the nominal reduced model at the band centre

    @property
    def u_design_mps(self) -> float:
        return 0.5 * (self.u_lo_mps + self.u_hi_mps)


#: the schedule: one lead-lag per 5 m/s band
LEADLAG_BANDS: tuple[LeadLagBand, ...] = (
    LeadLagBand(15.0, 20.0, 2.5),
    LeadLagBand(20.0, 25.0, 2.0),
    LeadLagBand(25.0, 30.0, 1.65),
    LeadLagBand(30.0, 35.0, 1.45),
)
#: lead pole / lead zero
LEAD_RATIO = 4.0
#: where the lead's phase peaks, in multiples of the band's nominal crossover
LEAD_CENTRE = 4.0


def reduced_tf(u_mps: float) -> ct.TransferFunction:
    """``G_hat`` of eqs. (20)-(21) at speed ``u_mps``, nominal Table 1 car."""
    r = reduced_model(NOMINAL.replace(u=u_mps))
    return ct.tf([r.f1, r.f0], [1.0, 0.0, 0.0])


def leadlag(
    u_design_mps: float,
    crossover_rad_s: float,
    ratio: float = LEAD_RATIO,
    centre: float = LEAD_CENTRE,
) -> ct.StateSpace:
    """The band controller from ``e`` [m] to ``delta_C`` [rad], continuous: the lead's zero at
    ``centre w_c / sqrt(ratio)``, its pole at ``centre w_c sqrt(ratio)``, the gain putting the
    nominal reduced model's crossover at ``u_design_mps`` at ``w_c``."""
    s = ct.tf([1.0, 0.0], [1.0])
    w_z = centre * crossover_rad_s / math.sqrt(ratio)
    w_p = centre * crossover_rad_s * math.sqrt(ratio)
    shape = (s / w_z + 1) / (s / w_p + 1)
    loop = reduced_tf(u_design_mps) * shape
    k = 1.0 / abs(complex(loop(1j * crossover_rad_s)))
    return ct.ss(k * shape)
