"""``rda design --plot DIR``: the paper's Figs. 6 and 7, and the loop's margins per corner."""

from __future__ import annotations

from pathlib import Path

import control as ct
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from controller_design.design import DesignReport
from controller_design.sampled_loop import loop_frequency_response, phase_margin
from controller_design.uncertainty import (
    OMEGA,
    frequency_response,
    plant_tf,
    relative_error_envelope,
)
from controller_design.weights import paper_weights
from vehicle_model.params import NOMINAL, table1_corners, table1_grid
from vehicle_model.reduced import reduced_model

SPEEDS = (15.0, 25.0, 35.0)
SPEED_COLOURS = {15.0: "tab:blue", 25.0: "tab:green", 35.0: "tab:red"}


def write_design_plots(report: DesignReport, out_dir: Path) -> list[Path]:
    """Write the three figures into ``out_dir``; return their paths."""
    return [
        fig6_frequency_responses(out_dir / "fig6-frequency-responses.png"),
        fig7_uncertainty(report, out_dir / "fig7-uncertainty.png"),
        loop_margins(report, out_dir / "loop-margins.png"),
    ]


def fig6_frequency_responses(path: Path) -> Path:
    """Fig. 6: the full model (eq. 8) over Table 1's grid against the reduced model (eq. 20)."""
    omega = np.logspace(-1, 2, 300)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(8, 7), sharex=True)
    for u in SPEEDS:
        colour = SPEED_COLOURS[u]
        for i, p in enumerate(table1_grid(3, speeds_mps=(u,))):
            g = frequency_response(plant_tf(p), omega)
            label = f"full model, Table 1 grid, {u:g} m/s" if i == 0 else None
            ax_m.semilogx(omega, 20 * np.log10(np.abs(g)), color=colour, lw=0.5, alpha=0.35,
                          label=label)  # fmt: skip
            ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(g))), color=colour, lw=0.5,
                          alpha=0.35)  # fmt: skip
        r = reduced_model(NOMINAL.replace(u=u))
        gh = frequency_response(ct.ss(r.A, r.B, r.C, 0.0), omega)
        label = "reduced model G_hat (nominal)" if u == SPEEDS[0] else None
        ax_m.semilogx(omega, 20 * np.log10(np.abs(gh)), color="k", ls="--", lw=1.5, label=label)
        ax_p.semilogx(omega, np.degrees(np.unwrap(np.angle(gh))), color="k", ls="--", lw=1.5)
    ax_m.set_ylabel("|G(jw)| [dB re 1 m/rad]")
    ax_p.set_ylabel("phase of G(jw) [deg]")
    ax_p.set_xlabel("frequency w [rad/s]")
    ax_m.set_title("Fig. 6: delta -> y_la, full 4th-order model vs reduced model")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def fig7_uncertainty(report: DesignReport, path: Path) -> Path:
    """Fig. 7: ``max |G/G_hat - 1|`` over Table 1, against the paper's and the fitted W_m."""
    fig, ax = plt.subplots(figsize=(8, 5))
    r = reduced_model(NOMINAL)
    nominal = ct.ss(r.A, r.B, r.C, 0.0)
    env = relative_error_envelope(nominal, table1_grid(3))
    ax.loglog(OMEGA, env.relative_error, color="k", lw=2.5,
              label="|G/G_hat - 1| envelope, one G_hat (25 m/s), Table 1 incl. speed")  # fmt: skip
    wm = np.abs(frequency_response(paper_weights().W_m, OMEGA))
    ax.loglog(OMEGA, wm, color="tab:purple", ls="--", lw=1.5, label="paper's W_m, eq. (23)")
    for i, b in enumerate(report.bands):
        colour = f"C{i}"
        plants = table1_grid(3, speeds_mps=tuple(np.linspace(b.u_lo_mps, b.u_hi_mps, 3)))
        band_env = relative_error_envelope(b.G_hat, plants)
        band = f"{b.u_lo_mps:g}-{b.u_hi_mps:g} m/s"
        ax.loglog(
            OMEGA, band_env.relative_error, color=colour, lw=1, label=f"envelope, band {band}"
        )
        ax.loglog(OMEGA, np.abs(frequency_response(b.weights.W_m, OMEGA)), color=colour, ls=":",
                  lw=1.5, label=f"fitted W_m, band {band}")  # fmt: skip
    ax.set_xlabel("frequency w [rad/s]")
    ax.set_ylabel("relative model error |G/G_hat - 1| [-]")
    ax.set_title(f"Fig. 7: multiplicative uncertainty (variant '{report.variant}')")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def loop_margins(report: DesignReport, path: Path) -> Path:
    """Per Table 1 corner: the loop gain |L| and phase at 15, 25, 35 m/s, crossover and phase
    margin marked (the chain the report certifies; camera hold as its mean response)."""
    timing = report.timing
    omega = np.logspace(-1, np.log10(np.pi / timing.camera_period_s), 500)
    fig, axes = plt.subplots(4, 4, figsize=(16, 13), sharex=True, sharey=True)
    corners = list(table1_corners((SPEEDS[0],)))
    for ax, c in zip(axes.flat, corners, strict=True):
        ax2 = ax.twinx()
        for u in SPEEDS:
            p = c.replace(u=u)
            K_d = report.band_for_speed(u).K_d
            L = loop_frequency_response(p, K_d, timing, omega)
            pm, wc = phase_margin(p, K_d, timing)
            colour = SPEED_COLOURS[u]
            ax.semilogx(omega, 20 * np.log10(np.abs(L)), color=colour, label=f"|L|, {u:g} m/s")
            phase = np.degrees(np.unwrap(np.angle(L)))
            ax2.semilogx(omega, phase, color=colour, ls=":", lw=1)
            if np.isfinite(wc):
                ax.plot([wc], [0.0], "o", color=colour)
                ax.annotate(
                    f"PM {pm:.0f} deg @ {wc:.1f} rad/s", (wc, 0.0), fontsize=6, color=colour,
                    xytext=(3, 4 + 8 * SPEEDS.index(u)), textcoords="offset points",
                )  # fmt: skip
        ax.axhline(0.0, color="grey", lw=0.8)
        ax2.axhline(-180.0, color="grey", lw=0.8, ls="--")
        ax2.set_ylim(-360, 0)
        ax.set_ylim(-40, 40)
        ax.set_title(f"m {c.m:g}, Iz {c.Iz:g}, Cf {c.Cf:g}, Cr {c.Cr:g}", fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax2.tick_params(labelsize=6)
    for ax in axes[-1]:
        ax.set_xlabel("frequency w [rad/s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("loop gain |L| [dB]")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    t = timing
    fig.suptitle(
        f"Loop gain per Table 1 corner (solid |L| [dB], dotted phase [deg], right axis; grey: "
        f"0 dB and -180 deg), variant '{report.variant}', camera {1 / t.camera_period_s:g} Hz + "
        f"{t.camera_latency_s * 1e3:g} ms, actuator {t.actuator_latency_s * 1e3:g} ms"
    )
    fig.tight_layout(rect=(0, 0, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
