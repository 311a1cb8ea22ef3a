"""Fig. 10-style plots: driver steering, y_la, Y (= y_cg) and the correction, over time."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from rda.trace import Trace
from rda_base.units import DEG_PER_RAD
from vehicle_model.highway import HIGHWAY

#: one colour and line style per method; no limit line uses any of them (limits are grey)
METHOD_STYLES: dict[str, tuple[str, object]] = {
    "proposed": ("tab:blue", "-"),
    "direct": ("tab:purple", "--"),
    "indirect": ("tab:green", "-."),
    "none": ("tab:brown", (0, (1, 1))),
}
#: for the other lines (another controller, a bus run): colours and styles left over
_SPARE_STYLES: tuple[tuple[str, object], ...] = (
    ("tab:red", (0, (5, 1, 1, 1))),
    ("tab:cyan", (0, (3, 1))),
    ("tab:pink", "-"),
)
LIMIT_COLOUR = "0.55"  #: grey


def plot_traces(
    traces: Mapping[str, Trace],
    path: str | Path,
    y_L_m: float = HIGHWAY.safe_limit_m,
    road_border_m: float = HIGHWAY.road_border_m,
    title: str = "",
    desired: Trace | None = None,
) -> None:
    """Four stacked panels sharing the time axis, one line per trace (method).

    ``desired`` draws the driver's true desired path (the shadow plant) as a dashed line.
    """
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    ax_dd, ax_la, ax_y, ax_dc = axes
    seen: set[str] = set()
    spare = 0
    for i, (label, tr) in enumerate(traces.items()):
        method = label.split(",")[0].split(" ")[0]
        if method in METHOD_STYLES and method not in seen:
            seen.add(method)
            color, ls = METHOD_STYLES[method]
        else:
            color, ls = _SPARE_STYLES[spare % len(_SPARE_STYLES)]
            spare += 1
        kw = {"color": color, "ls": ls, "lw": 1.6, "label": label}
        if i == 0:
            ax_dd.plot(tr.t_s, tr.delta_driver_rad * DEG_PER_RAD, color="k", label="driver")
        ax_la.plot(tr.t_s, tr.y_la_m, **kw)
        ax_y.plot(tr.t_s, tr.y_cg_m, **kw)
        ax_dc.plot(tr.t_s, tr.delta_correction_rad * DEG_PER_RAD, **kw)
    ref = desired if desired is not None else next(iter(traces.values()))
    ax_la.plot(ref.t_s, ref.y_la_desired_true_m, "k--", lw=1, label="driver's desired path")
    if "y_cg_desired_true_m" in ref.extra:
        ax_y.plot(ref.t_s, ref.extra["y_cg_desired_true_m"], "k--", lw=1, label="desired")
    for ax, limit, name in (
        (ax_la, y_L_m, "safety limit y_L"),
        (ax_y, road_border_m, "road border"),
    ):
        ax.axhline(limit, color=LIMIT_COLOUR, ls=":", lw=1.5, label=name)
        ax.axhline(-limit, color=LIMIT_COLOUR, ls=":", lw=1.5)
        ax.set_ylim(-1.6 * road_border_m, 1.6 * road_border_m)
    ax_dd.set_ylabel("driver steering\ndelta_d [deg]")
    ax_la.set_ylabel("look-ahead offset\ny_la [m]")
    ax_y.set_ylabel("lateral position\nY = y_cg [m]")
    ax_dc.set_ylabel("correction\ndelta_C [deg]")
    ax_dc.set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
