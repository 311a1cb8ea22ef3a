"""``rda bench``'s campaign figures: the batch simulator's throughput, and the same closed loop
simulated one vehicle at a time with python-control, the tool a user would otherwise reach for.

``campaign_vehicle_seconds_per_s``
    Simulated vehicle-seconds over wall time of :func:`rda.campaign.run_campaign` (``n``
    vehicles of ``fig10`` / ``proposed`` on every local core; sampling, processes, reduction
    included; not the report or the interpreter's start).
``campaign_speedup_vs_python_control``
    Wall time of one python-control run of the same loop (:func:`python_control_run`, the
    median of a few) over the campaign's wall time per vehicle. ``also`` holds the same ratio
    against the lighter loop (``campaign_speedup_vs_python_control_100hz``, below).

What python-control simulates (:func:`closed_loop_nlsys`): the closed loop as one discrete-time
nonlinear I/O system (``control.nlsys``) stepped by ``control.input_output_response`` at the
batch's plant rate, 1 kHz: the truth plant (eq. 8 plus ``y_cg``, exact ZOH over 1 ms, the
driver and the road sampled every 1 ms) and the shadow plant, and once every gateway period
the camera (25 Hz frames, the latency as a shift register, the frame held), the DDE's
``G_hat`` (eq. 20-21) with its history aligned to the held frame's exposure (eq. 15), the
saturation ``sat(y_la_d_hat)`` (eqs. 14, 16), the band controller ``G_C`` (13), and the
actuator's latency FIFO, rate limit and saturation. What it leaves out, which the batch runs:
the camera noise (one draw per frame), the gateway's limits and mode machine (fig10 stays
inside the limits; the arming shifts the correction by ~1e-3), the speed schedule (fig10's
speed is constant). A linear loop (``control.feedback`` of LTI systems) would drop the
saturations, and so would not be the same closed loop.

The lighter loop (``plant_dt_s=None``) steps everything at the gateway period: the driver held
over each 10 ms, the camera at 100 Hz (no 25 Hz hold). It is ~8x cheaper for python-control
and not the loop the campaign simulates; it is kept as the conservative figure.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rda_base.errors import UsageError
from vehicle_model.discretise import zoh
from vehicle_model.highway import HIGHWAY
from vehicle_model.params import NOMINAL, VehicleParams
from vehicle_model.reduced import understeer_gradient
from vehicle_sim.plant import linear_plant_matrices
from vehicle_sim.scenarios import get_scenario
from vehicle_sim.sensors import DEFAULT_CHAIN, SensorChain, periods
from vehicle_sim.simulator import PLANT_DT_S


def measure_campaign(n: int, scenario: str = "fig10", method: str = "proposed") -> dict[str, Any]:
    """Run a campaign of ``n`` vehicles and return its throughput and wall time."""
    from rda.campaign import run_campaign

    if n < 1:
        raise UsageError(f"expected a campaign of >= 1 vehicle, but got {n}")
    res = run_campaign(n, [scenario], [method], seed=0)
    return {
        "campaign_vehicle_seconds_per_s": res.vehicle_seconds / res.wall_s,
        "campaign_wall_s": res.wall_s,
        "campaign_vehicles": n,
        "campaign_workers": res.workers,
    }


def closed_loop_nlsys(
    params: VehicleParams = NOMINAL,
    chain: SensorChain = DEFAULT_CHAIN,
    plant_dt_s: float | None = PLANT_DT_S,
) -> tuple[Any, float, Callable[[float], np.ndarray]]:
    """The closed loop (see the module docstring) as a ``control.nlsys``; its ``dt``; and the
    state of the loop at rest at a lateral offset ``y0`` [m], as ``rda simulate`` starts it
    (both plants there, and the camera's exposures and held frame too: it ran before t = 0).

    ``plant_dt_s`` is the system's step: the plant's exact ZOH and the driver's sampling
    (1 kHz, as the batch and ``rda simulate``); the gateway's part (camera, DDE, ``G_C``,
    actuator) runs on every ``period / plant_dt_s``-th step. None steps the whole loop at the
    gateway period, the driver held over it (the lighter loop).
    """
    import control as ct

    from gateway.controller import load_bank

    bank = load_bank()
    period = bank.dt_s
    dt = period if plant_dt_s is None else plant_dt_s
    sub = round(period / dt)
    if sub < 1 or abs(sub * dt - period) > 1e-12:
        raise UsageError(f"the plant step {dt:g} s must divide the gateway period {period:g} s")
    band = bank.bands[int(bank.band_index(params.u))].discrete
    Ac, Bc, Cc, Dc = band.A, band.B[:, 0], band.C[0, :], float(band.D[0, 0])
    A, B = linear_plant_matrices(params)
    Ad, Bd = zoh(A, B, dt)  # inputs [delta, w]
    every = periods(chain.camera_period_s, period, "camera_rate_hz (its period)")
    d = periods(chain.camera_latency_s, period, "camera_latency_s")
    lat = periods(chain.actuator_latency_s, period, "actuator_latency_s")
    cal, u = NOMINAL, params.u
    f0 = 1.0 / (cal.l / u**2 + understeer_gradient(cal))  # (21)
    g1 = f0 * period * ((cal.x_la + cal.b) / u + 0.5 * period)  # ZOH of (20), as the law's
    g2 = f0 * period / u
    yL = HIGHWAY.safe_limit_m
    step_max = chain.actuator_max_rate_rad_s * period
    max_angle = chain.actuator_max_angle_rad
    nc = Ac.shape[0]
    nh = d + every  # the DDE's history reaches back to the held frame's exposure
    # state: truth 5 | shadow 5 | step in the period, period | G_hat 2 | G_C nc |
    #        exposures d+1 | held frame, its period | G_hat history nh | pipe lat | applied
    i_sh, i_j = 5, 10
    i_g = i_j + 2
    i_c = i_g + 2
    i_exp = i_c + nc
    i_cam = i_exp + d + 1
    i_hist = i_cam + 2
    i_pipe = i_hist + nh
    i_app = i_pipe + lat
    nx = i_app + 1

    def gateway_period(x: np.ndarray, xn: np.ndarray) -> None:
        """The camera, the DDE with its alignment, sat, G_C and the actuator, once a period."""
        k = x[i_j + 1]
        truth, xg, xc = x[:5], x[i_g:i_c], x[i_c:i_exp]
        exposures, hist, pipe, applied = x[i_exp:i_cam], x[i_hist:i_pipe], x[i_pipe:i_app], x[i_app]
        # the camera: this period's exposure joins; a frame d periods after a grid exposure
        exposures_n = np.concatenate(([truth[2]], exposures[:-1]))
        y, published = x[i_cam], x[i_cam + 1]
        if round(k - d) % every == 0:
            y, published = exposures_n[-1], k
        lag = min(round(d + k - published), nh - 1)  # the frame's age, in periods
        # (15): y_la - G_hat delta_C at the exposure instant; G_hat integrates the applied angle
        xg_n = np.array([xg[0] + u * period * xg[1] + g1 * applied, xg[1] + g2 * applied])
        hist_n = np.concatenate(([xg_n[0]], hist[:-1]))
        y_d = min(max(y - hist_n[lag], -yL), yL)  # (14), (16)
        e = y_d - y
        cmd = float(Cc @ xc) + Dc * e  # (13)
        xc_n = Ac @ xc + Bc * e
        # the actuator: latency, rate limit, saturation
        queued = np.concatenate((pipe, [cmd]))
        target, pipe_n = queued[0], queued[1:]
        moved = min(max(target - applied, -step_max), step_max)
        xn[i_g:i_c], xn[i_c:i_exp], xn[i_exp:i_cam] = xg_n, xc_n, exposures_n
        xn[i_cam], xn[i_cam + 1], xn[i_hist:i_pipe] = y, published, hist_n
        xn[i_pipe:i_app] = pipe_n
        xn[i_app] = min(max(applied + moved, -max_angle), max_angle)

    def update(t: float, x: np.ndarray, w: np.ndarray, p: dict[str, Any]) -> np.ndarray:
        xn = x.copy()
        j = round(x[i_j])
        if j == 0:
            gateway_period(x, xn)
        delta_d, curvature = float(w[0]), float(w[1])
        xn[:5] = Ad @ x[:5] + Bd @ np.array([delta_d + xn[i_app], curvature])
        xn[i_sh:i_j] = Ad @ x[i_sh:i_j] + Bd @ np.array([delta_d, curvature])
        xn[i_j] = (j + 1) % sub
        xn[i_j + 1] = x[i_j + 1] + (j + 1 == sub)
        return xn

    def output(t: float, x: np.ndarray, w: np.ndarray, p: dict[str, Any]) -> np.ndarray:
        return np.array([x[2], x[4], x[i_app]])  # y_la, y_cg, the applied correction

    def rest_state(y0_m: float) -> np.ndarray:
        x0 = np.zeros(nx)
        x0[[2, 4, i_sh + 2, i_sh + 4]] = y0_m  # truth and shadow: y_la, y_cg
        x0[i_exp:i_cam] = y0_m
        x0[i_cam] = y0_m  # the held frame
        x0[i_cam + 1] = -((-d) % every)  # the period it was published in (<= 0)
        return x0

    sys_ = ct.nlsys(
        update, output, inputs=["delta_driver", "curvature"],
        outputs=["y_la", "y_cg", "delta_applied"], states=nx, dt=dt, name="rda_closed_loop",
    )  # fmt: skip
    return sys_, dt, rest_state


def python_control_run(
    scenario: str = "fig10",
    plant_dt_s: float | None = PLANT_DT_S,
    chain: SensorChain = DEFAULT_CHAIN,
) -> tuple[float, Any]:
    """One run of the scenario with ``control.input_output_response``: (wall [s], response)."""
    import control as ct

    sc = get_scenario(scenario)
    sys_, dt, rest_state = closed_loop_nlsys(chain=chain, plant_dt_s=plant_dt_s)
    steps = int(np.floor(sc.duration_s / dt + 1e-9))
    t = np.asarray(np.arange(steps) * dt, dtype=np.float64)
    inputs = np.vstack([sc.driver(t), sc.road.curvature_at(t)])
    x0 = rest_state(sc.y0_m)
    t0 = time.perf_counter()
    resp = ct.input_output_response(sys_, t, inputs, x0)
    return time.perf_counter() - t0, resp


def measure_speedup(
    campaign_wall_s: float, campaign_vehicles: int, runs: int = 3, scenario: str = "fig10"
) -> dict[str, Any]:
    """python-control's wall per run (median of ``runs``) over the campaign's per vehicle:
    the same loop at 1 kHz, and the lighter loop at the gateway period."""
    per_run = statistics.median(python_control_run(scenario)[0] for _ in range(runs))
    chain = DEFAULT_CHAIN.with_overrides({"camera_rate_hz": 100.0})
    light = statistics.median(
        python_control_run(scenario, None, chain)[0] for _ in range(runs)
    )  # fmt: skip
    per_vehicle = campaign_wall_s / campaign_vehicles
    return {
        "campaign_speedup_vs_python_control": per_run / per_vehicle,
        "campaign_speedup_vs_python_control_100hz": light / per_vehicle,
        "python_control_run_s": per_run,
        "python_control_100hz_run_s": light,
        "python_control_runs": runs,
        "campaign_wall_per_vehicle_s": per_vehicle,
    }
