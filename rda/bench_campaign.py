"""``rda bench``'s campaign figures: the batch simulator's throughput, and the same closed loop
simulated one vehicle at a time with python-control, the tool a user would otherwise reach for.

``campaign_vehicle_seconds_per_s``
    Simulated vehicle-seconds over wall time of :func:`rda.campaign.run_campaign` (``n``
    vehicles of ``fig10`` / ``proposed`` on every local core; sampling, processes, reduction
    included; not the report or the interpreter's start).
``campaign_speedup_vs_python_control``
    Wall time of one python-control run (:func:`python_control_run`, the median of a few)
    over the campaign's wall time per vehicle.

What python-control simulates (:func:`closed_loop_nlsys`): the closed loop as one discrete-time
nonlinear I/O system (``control.nlsys``, ``dt`` = the gateway period) stepped by
``control.input_output_response``. Its state is the truth plant (eq. 8 plus ``y_cg``, exact
ZOH over the period), the camera latency as a shift register, the DDE's ``G_hat`` (eq. 20-21)
with its history aligned to the camera sample (eq. 15), the saturation ``sat(y_la_d_hat)``
(eqs. 14, 16), the band controller ``G_C`` (13), and the actuator's latency FIFO, rate limit
and saturation. It is *lighter* than the batch's loop, which favours python-control: the
driver is held over each 10 ms period (the batch samples it at 1 kHz), the camera is not held
at 25 Hz, there is no camera noise and no shadow plant. A linear loop (``control.feedback``
of LTI systems) would drop the saturations, and so would not be the same closed loop.
"""

from __future__ import annotations

import statistics
import time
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
    params: VehicleParams = NOMINAL, chain: SensorChain = DEFAULT_CHAIN
) -> tuple[Any, float]:
    """The closed loop (see the module docstring) as a ``control.nlsys``; and its ``dt``."""
    import control as ct

    from gateway.controller import load_bank

    bank = load_bank()
    dt = bank.dt_s
    band = bank.bands[int(bank.band_index(params.u))].discrete
    Ac, Bc, Cc, Dc = band.A, band.B[:, 0], band.C[0, :], float(band.D[0, 0])
    A, B = linear_plant_matrices(params)
    Ad, Bd = zoh(A, B[:, :1], dt)
    Bd = Bd[:, 0]
    d = periods(chain.camera_latency_s, dt, "camera_latency_s")
    lat = periods(chain.actuator_latency_s, dt, "actuator_latency_s")
    cal, u = NOMINAL, params.u
    f0 = 1.0 / (cal.l / u**2 + understeer_gradient(cal))  # (21)
    g1 = f0 * dt * ((cal.x_la + cal.b) / u + 0.5 * dt)  # ZOH of (20), as the law's
    g2 = f0 * dt / u
    yL = HIGHWAY.safe_limit_m
    step_max, max_angle = chain.actuator_max_rate_rad_s * dt, chain.actuator_max_angle_rad
    nc = Ac.shape[0]
    # state: plant 5 | G_hat 2 | G_C nc | camera d+1 | G_hat history d+1 | pipe lat | applied
    i_g, i_c = 5, 7
    i_cam = i_c + nc
    i_hist = i_cam + d + 1
    i_pipe = i_hist + d + 1
    i_app = i_pipe + lat
    nx = i_app + 1

    def update(t: float, x: np.ndarray, dd: np.ndarray, p: dict[str, Any]) -> np.ndarray:
        xn = np.empty(nx)
        plant, xg, xc = x[:5], x[i_g:i_c], x[i_c:i_cam]
        cam, hist, pipe, applied = x[i_cam:i_hist], x[i_hist:i_pipe], x[i_pipe:i_app], x[i_app]
        # the camera: this period's exposure enters, the one d periods ago is seen
        cam_n = np.concatenate(([plant[2]], cam[:-1]))
        y = cam_n[-1]
        # (15): y_la - G_hat delta_C at the exposure instant; G_hat integrates the applied angle
        xg_n = np.array([xg[0] + u * dt * xg[1] + g1 * applied, xg[1] + g2 * applied])
        hist_n = np.concatenate(([xg_n[0]], hist[:-1]))
        y_d = min(max(y - hist_n[-1], -yL), yL)  # (14), (16)
        e = y_d - y
        cmd = float(Cc @ xc) + Dc * e  # (13)
        xc_n = Ac @ xc + Bc * e
        # the actuator: latency, rate limit, saturation
        queued = np.concatenate((pipe, [cmd]))
        target, pipe_n = queued[0], queued[1:]
        moved = min(max(target - applied, -step_max), step_max)
        applied_n = min(max(applied + moved, -max_angle), max_angle)
        xn[:5] = Ad @ plant + Bd * (float(dd[0]) + applied_n)
        xn[i_g:i_c], xn[i_c:i_cam], xn[i_cam:i_hist], xn[i_hist:i_pipe] = xg_n, xc_n, cam_n, hist_n
        xn[i_pipe:i_app], xn[i_app] = pipe_n, applied_n
        return xn

    def output(t: float, x: np.ndarray, dd: np.ndarray, p: dict[str, Any]) -> np.ndarray:
        return np.array([x[2], x[4], x[i_app]])  # y_la, y_cg, the applied correction

    sys_ = ct.nlsys(
        update, output, inputs=["delta_driver"], outputs=["y_la", "y_cg", "delta_applied"],
        states=nx, dt=dt, name="rda_closed_loop",
    )  # fmt: skip
    return sys_, dt


def python_control_run(scenario: str = "fig10") -> tuple[float, Any]:
    """One run of the scenario with ``control.input_output_response``: (wall [s], response)."""
    import control as ct

    sc = get_scenario(scenario)
    sys_, dt = closed_loop_nlsys()
    steps = int(np.floor(sc.duration_s / dt + 1e-9))
    t = np.asarray(np.arange(steps) * dt, dtype=np.float64)
    x0 = np.zeros(sys_.nstates)
    x0[2] = x0[4] = sc.y0_m
    t0 = time.perf_counter()
    resp = ct.input_output_response(sys_, t, sc.driver(t), x0)
    return time.perf_counter() - t0, resp


def measure_speedup(
    campaign_wall_s: float, campaign_vehicles: int, runs: int = 3, scenario: str = "fig10"
) -> dict[str, Any]:
    """python-control's wall per run (median of ``runs``) over the campaign's per vehicle."""
    walls = [python_control_run(scenario)[0] for _ in range(runs)]
    per_run = statistics.median(walls)
    per_vehicle = campaign_wall_s / campaign_vehicles
    return {
        "campaign_speedup_vs_python_control": per_run / per_vehicle,
        "python_control_run_s": per_run,
        "python_control_runs": runs,
        "campaign_wall_per_vehicle_s": per_vehicle,
    }
