"""``rda design``: synthesise, reduce, discretise and certify the controller."""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path
from typing import Any

from rda_base.errors import UsageError

HELP = "design and certify the H-infinity controller (needs slycot)"


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "design",
        help=HELP,
        description=(
            "Run the controller design of Section 4: reduced model (eqs. 20-21), a check of the "
            "uncertainty weight W_m against the true error over Table 1 (Fig. 7), H-infinity "
            "synthesis on the Fig. 8 interconnection, removal of non-physical fast poles, "
            "Tustin discretisation, and closed-loop stability of the full 4th-order model at "
            "every Table 1 corner x {15, 25, 35} m/s."
        ),
    )
    p.add_argument(
        "--variant",
        choices=["scheduled", "paper"],
        default="scheduled",
        help="'paper': the paper's weights and W_m exactly, one controller; 'scheduled' "
        "(default): speed-scheduled bands with a fitted W_m, certified over Table 1",
    )
    p.add_argument("--dt", type=float, default=0.01, help="gateway sample time [s] (default 0.01)")
    p.add_argument(
        "--json", action="store_true", help="print one JSON object instead of the report"
    )
    p.add_argument(
        "--export", type=Path, metavar="PATH.json", help="write the controller used at --speed"
    )
    p.add_argument(
        "--speed", type=float, default=None, help="speed [m/s] for --export (default: nominal 25)"
    )
    p.add_argument(
        "--bank",
        type=Path,
        metavar="PATH.json",
        help="write all speed bands (the gateway's format)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        import slycot  # noqa: F401
    except ImportError as exc:
        raise UsageError(
            "rda design needs slycot for H-infinity synthesis; install it with "
            "pip install 'rda-gateway[design]'"
        ) from exc
    from controller_design.design import design
    from vehicle_model.params import NOMINAL, TABLE1_RANGES

    if not args.dt > 0:
        raise UsageError(f"--dt must be > 0 s, got {args.dt}")
    speed = NOMINAL.u if args.speed is None else args.speed
    lo, hi = TABLE1_RANGES["u"]
    if not lo <= speed <= hi:
        raise UsageError(f"--speed {speed} m/s is outside Table 1's range; expected {lo}..{hi}")
    progress = None if args.json else (lambda m: print(f"  .. {m}", file=sys.stderr))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        report = design(args.variant, args.dt, progress=progress)
    summary = report.to_json()
    if args.export:
        args.export.write_text(json.dumps(report.export(speed), indent=1) + "\n")
    if args.bank:
        args.bank.write_text(json.dumps(report.bank(), indent=1) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_report(summary))
        if args.export:
            print(f"controller at {speed:g} m/s written to {args.export}")
        if args.bank:
            print(f"controller bank written to {args.bank}")
    return 0


def _params_text(p: dict[str, float]) -> str:
    return ", ".join(f"{k}={v:g}" for k, v in p.items())


def format_report(j: dict[str, Any]) -> str:
    def ok(flag: object) -> str:
        return "yes" if flag else "NO"

    lines = [
        f"Controller design, variant '{j['variant']}'",
        f"  sample time            {j['sample_time_s'] * 1e3:g} ms (Tustin)",
        f"  controller order       {j['controller_order']} "
        f"(hinfsyn gave {j['controller_order_before_reduction']}; fast poles residualised)",
        f"  gamma (worst band)     {j['gamma']:.4f}   (paper claims < 1)",
        f"  max |W_m T|            {j['robust_stability_peak']:.4f}   (robust stability needs < 1)",
        f"  W_m bounds |G/G_hat-1| {ok(j['uncertainty_bound_holds'])}",
        f"  stable at all corners  {ok(j['stable_at_all_corners'])} "
        f"({j['corners_checked']} = 16 Table 1 corners x 3 speeds; continuous "
        f"{ok(j['stable_at_all_corners_continuous'])}, discrete "
        f"{ok(j['stable_at_all_corners_discrete'])})",
    ]
    for c in j["unstable_corners"]:
        lines.append("    unstable: " + _params_text(c))
    if j.get("paper_W_m_bound"):
        pb = j["paper_W_m_bound"]
        lines.append(
            f"  paper's W_m (eq. 23) with nominal G_hat: bound holds {ok(pb['holds'])}; "
            f"worst |G/G_hat-1|/|W_m| = {pb['worst_ratio']:.2f} at {pb['omega_worst_rad_s']:.3g} "
            f"rad/s; {pb['violating_plants']}/{pb['plants_checked']} grid plants violate it"
        )
        if pb.get("worst_plant"):
            lines.append("    worst at " + _params_text(pb["worst_plant"]))
    lines.append("  bands:")
    for b in j["bands"]:
        ub = b["uncertainty_bound"]
        lines.append(
            f"    {b['speed_band_mps'][0]:4.0f}-{b['speed_band_mps'][1]:<4.0f} m/s  "
            f"gamma {b['gamma']:.3f}  |W_m T| {b['robust_stability_peak']:.3f}  "
            f"|T| {b['T_peak']:.3f}  W_m bound {ok(ub['holds'])} "
            f"(worst ratio {ub['worst_ratio']:.2f} over {ub['plants_checked']} plants)"
        )
        if not ub["holds"] and ub.get("worst_plant"):
            lines.append(
                f"      worst at {_params_text(ub['worst_plant'])}, "
                f"{ub['omega_worst_rad_s']:.3g} rad/s; {ub['violating_plants']} plants violate it"
            )
    lines.append(
        "  note: with the paper's weights gamma >= |W_u(0) W_d(0)| = 1, because G_hat's two "
        "integrators force T(0) = 1 (see controller_design/synthesis.py)."
    )
    return "\n".join(lines)
