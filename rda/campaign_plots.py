"""``rda campaign --plot DIR``: histograms of the correction metrics and a parameter-space
scatter of the worst metric (max ``|y_cg|``), one PNG each, matplotlib's Agg backend."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from numpy.typing import NDArray

from gateway.limits import max_angle_rad
from rda.campaign import CampaignResult
from rda.plots import LIMIT_COLOUR, METHOD_STYLES
from rda_base.units import DEG_PER_RAD
from vehicle_model.highway import HIGHWAY

FloatArray = NDArray[np.float64]

HISTOGRAMS = (
    ("correction_before_first_unsafe_rad", "|delta_C| before the driver's path is unsafe [deg]"),
    ("residual_correction_rad", "residual |delta_C| at the end [deg]"),
    ("request_over_authority", "peak request / authority at the vehicle's speed [-]"),
)
#: (x, y) pairs of the scatter, each from the campaign's samples; units in the labels
SCATTER = (
    ("Cf", "Cr", "front cornering stiffness Cf [N/rad]", "rear cornering stiffness Cr [N/rad]"),
    ("u", "camera_latency_s", "speed u [m/s]", "camera latency [ms]"),
    ("driver_gain", "driver_time_scale", "driver gain [-]", "driver time scale [-]"),
    ("m", "Iz", "mass m [kg]", "yaw inertia Iz [kg m^2]"),
)


def _colour(method: str) -> str:
    return METHOD_STYLES.get(method, ("tab:red", "-"))[0]


def _histogram_values(
    res: CampaignResult, scenario: str, method: str, name: str, authority: FloatArray
) -> FloatArray:
    done = res.done[(scenario, method)]
    metrics = res.metrics[(scenario, method)]
    if name == "request_over_authority":
        ratio: FloatArray = metrics["max_abs_request_rad"][done] / authority[done]
        return ratio
    degrees: FloatArray = metrics[name][done] * DEG_PER_RAD
    return degrees


def plot_campaign(res: CampaignResult, out_dir: str | Path) -> list[Path]:
    """Write the PNGs into ``out_dir`` (created) and return their paths: one figure of
    histograms per scenario with any vehicle run, one scatter per (scenario, method) run.
    After Ctrl-C the titles count the vehicles that ran, not those asked for."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    authority = np.array([max_angle_rad(c.params.u) for c in res.cases])
    for scenario in res.scenarios:
        ran = {m: int(res.done[(scenario, m)].sum()) for m in res.methods}
        if not any(ran.values()):
            continue
        fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), layout="constrained")
        for ax, (name, label) in zip(axes, HISTOGRAMS, strict=True):
            values = {m: _histogram_values(res, scenario, m, name, authority) for m in res.methods}
            top = max([float(v.max()) for v in values.values() if v.size] + [1e-3])
            if name == "request_over_authority":
                top = max(top, 1.0)
            bins = np.linspace(0.0, 1.02 * top, 52)  # one set of bins, from 0: angles are >= 0
            for method, v in values.items():
                if v.size:
                    ax.hist(
                        v, bins=bins, histtype="step", lw=1.5, color=_colour(method), label=method
                    )
            if name == "request_over_authority":
                ax.axvline(1.0, color=LIMIT_COLOUR, ls="--", label="authority")
            ax.set_xlabel(label)
            ax.set_ylabel("vehicles [-]")
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=8)
        if len(set(ran.values())) == 1:
            counted = f"{next(iter(ran.values()))} vehicles"
        else:
            counted = "vehicles run: " + ", ".join(f"{m} {k}" for m, k in ran.items())
        partial = "" if all(k == res.n for k in ran.values()) else f" of {res.n} asked"
        fig.suptitle(f"{scenario}: {counted}{partial}, seed {res.seed}")
        path = out / f"campaign-{scenario}-histograms.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
        for method in res.methods:
            if ran[method]:
                paths.append(_scatter(res, scenario, method, out))
    return paths


def _sample_values(res: CampaignResult, name: str) -> np.ndarray:
    cases = res.cases
    if name == "camera_latency_s":
        return np.array([c.sensors.camera_latency_s * 1e3 for c in cases])
    if name in ("driver_gain", "driver_time_scale"):
        return np.array([getattr(c, name) for c in cases])
    return np.array([getattr(c.params, name) for c in cases])


def _scatter(res: CampaignResult, scenario: str, method: str, out: Path) -> Path:
    done = res.done[(scenario, method)]
    y_cg = res.metrics[(scenario, method)]["max_abs_y_cg_m"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 9), layout="constrained")
    vmax = max(HIGHWAY.road_border_m, float(np.nanmax(y_cg)) if done.any() else 0.0)
    sc = None
    for ax, (x, y, xl, yl) in zip(axes.flat, SCATTER, strict=True):
        xs, ys = _sample_values(res, x)[done], _sample_values(res, y)[done]
        sc = ax.scatter(xs, ys, c=y_cg[done], s=6, cmap="viridis", vmin=0.0, vmax=vmax)
        departed = res.metrics[(scenario, method)]["departed"][done] > 0.5
        if departed.any():
            ax.scatter(xs[departed], ys[departed], s=18, facecolors="none", edgecolors="r",
                       label="left the road")  # fmt: skip
            ax.legend(fontsize=8)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
    if sc is not None:
        fig.colorbar(sc, ax=axes, label="max |y_cg| [m] (road border "
                     f"{HIGHWAY.road_border_m:g} m)")  # fmt: skip
    fig.suptitle(
        f"{scenario} / {method}: the worst metric over the sampled space "
        f"({int(done.sum())} vehicles)"
    )
    path = out / f"campaign-{scenario}-{method}-scatter.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
