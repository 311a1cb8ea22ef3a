"""``rda design``: synthesise, reduce, discretise and certify the controller."""

from __future__ import annotations

import argparse
import json
import os
import sys
import warnings
from pathlib import Path
from typing import Any

from rda_base.errors import UsageError

HELP = "design and certify the controller: lead-lag or H-infinity bands (needs slycot)"
#: the shortest --dt [s]: the plant's own 1 kHz step
MIN_DT_S = 1e-3
#: the --sensor settings the design's sampled-data loop takes (controller_design.sampled_loop)
DESIGN_SENSORS = ("camera_rate_hz", "camera_latency_s", "actuator_latency_s")


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "design",
        help=HELP,
        description=(
            "Run the controller design of Section 4: reduced model (eqs. 20-21), a check of the "
            "uncertainty weight W_m against the true error over Table 1 (Fig. 7), the "
            "controller (a speed-scheduled lead-lag by default, H-infinity for the other "
            "variants), Tustin discretisation, closed-loop stability of the full 4th-order model "
            "at every Table 1 corner x {15, 25, 35} m/s, and the certification of the sampled-"
            "data loop as it runs (25 Hz camera with latency, actuator latency, 100 Hz gateway; "
            "lifted multirate closed loop at every corner x 15..35 m/s in 1 m/s steps): "
            "certified camera latency, delay, phase and gain margins, damping, worst corners."
        ),
    )
    p.add_argument(
        "--variant",
        choices=["leadlag", "hinf-2026", "paper"],
        default="leadlag",
        help="'leadlag' (default): speed-scheduled lead-lag designed for the camera's latency; "
        "'hinf-2026': the H-infinity bank packaged before (fitted W_m per band); 'paper': the "
        "paper's weights and W_m exactly, one controller",
    )
    p.add_argument(
        "--sensor",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="the chain to certify for (as in 'rda simulate --sensor'): camera_rate_hz, "
        "camera_latency_s, actuator_latency_s; repeatable",
    )
    p.add_argument(
        "--latency-max",
        type=float,
        default=0.1,
        metavar="S",
        help="camera latency the loop must be stable up to [s] (default 0.1)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        metavar="DIR",
        help="write Fig. 6, Fig. 7 and the loop margins per corner as PNGs into DIR",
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
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="local processes that certify the sampled-data loop's plants (default and at "
        "most: one per core; 1 runs them in this process)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        import slycot  # noqa: F401
        import threadpoolctl  # noqa: F401
    except ImportError as exc:
        raise UsageError(
            f"rda design needs {exc.name or 'slycot'} (slycot for H-infinity synthesis, "
            "threadpoolctl for the certification's one BLAS thread); install them with "
            "pip install 'rda-gateway[design]'"
        ) from exc
    from controller_design.design import design
    from controller_design.sampled_loop import LoopTiming
    from rda.outputs import (
        check_distinct,
        check_output_file,
        check_output_folder,
        write_json,
        writing,
    )
    from vehicle_model.params import NOMINAL, TABLE1_RANGES
    from vehicle_sim.sensors import parse_sensor, periods

    if not MIN_DT_S <= args.dt <= 1.0:  # also nan and inf; 1e-8 s asked numpy for 728 TiB
        raise UsageError(
            f"expected --dt in [{MIN_DT_S:g}, 1] s (the plant's own step at least), but got "
            f"{args.dt:g}"
        )
    if not 0.0 <= args.latency_max <= 0.25:
        raise UsageError(f"--latency-max must be in [0, 0.25] s, got {args.latency_max}")
    periods(args.latency_max, args.dt, "--latency-max")
    unused = sorted(
        {item.partition("=")[0].strip() for item in args.sensor or []} - set(DESIGN_SENSORS)
    )
    if unused:  # the design does not model them: silently ignored before
        raise UsageError(
            f"--sensor {', '.join(unused)}: the design's loop takes only "
            f"{', '.join(DESIGN_SENSORS)}"
        )
    chain = parse_sensor(args.sensor)
    if chain.camera_latency_s > args.latency_max + 1e-12:
        raise UsageError(
            f"--sensor camera_latency_s={chain.camera_latency_s:g} is above --latency-max "
            f"{args.latency_max:g} s; expected the chain within what is certified"
        )
    timing = LoopTiming(
        dt_s=args.dt,
        camera_period_s=periods(chain.camera_period_s, args.dt, "camera_rate_hz (its period)")
        * args.dt,
        camera_latency_s=periods(chain.camera_latency_s, args.dt, "camera_latency_s") * args.dt,
        actuator_latency_s=periods(chain.actuator_latency_s, args.dt, "actuator_latency_s")
        * args.dt,
    )
    speed = NOMINAL.u if args.speed is None else args.speed
    lo, hi = TABLE1_RANGES["u"]
    if not lo <= speed <= hi:
        raise UsageError(f"--speed {speed} m/s is outside Table 1's range; expected {lo}..{hi}")
    # before the design's minute of work, not after it (once a traceback at the end)
    check_distinct([("--export", args.export), ("--bank", args.bank), ("--plot", args.plot)])
    check_output_file("--export", args.export)
    check_output_file("--bank", args.bank)
    check_output_folder("--plot", args.plot)
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"expected --workers >= 1, but got {args.workers}")
    cores = os.cpu_count() or 1
    workers = min(args.workers or cores, cores)  # more would only share the cores
    from rda.progress import Progress
    from rda.workers import local_map

    progress = None if args.json else (lambda m: print(f"  .. {m}", file=sys.stderr))
    with (
        warnings.catch_warnings(),
        Progress(not (args.json or args.no_progress), "design", "plants") as update,
        local_map(workers, update) as map_plants,
    ):
        warnings.simplefilter("ignore", FutureWarning)
        report = design(
            args.variant,
            args.dt,
            progress=progress,
            timing=timing,
            camera_latency_max_s=args.latency_max,
            map_plants=map_plants,
        )
    summary = report.to_json()
    if args.plot:
        from rda.design_plots import write_design_plots

        args.plot.mkdir(parents=True, exist_ok=True)
        with writing("--plot", args.plot):
            written = write_design_plots(report, args.plot)
    if args.export:
        write_json("--export", args.export, report.export(speed))
    if args.bank:
        write_json("--bank", args.bank, report.bank())
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_report(summary))
        if args.export:
            print(f"controller at {speed:g} m/s written to {args.export}")
        if args.bank:
            print(f"controller bank written to {args.bank}")
        if args.plot:
            print(f"plots written to {args.plot}: {', '.join(p.name for p in written)}")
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
        + (
            "(a lead-lag: nothing to reduce)"
            if j["variant"] == "leadlag"
            else f"(hinfsyn gave {j['controller_order_before_reduction']}; fast poles residualised)"
        ),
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
    if j["variant"] == "leadlag":
        lines.append(
            "  note: 'leadlag' is not an H-infinity design; its gamma is the norm its loop reaches "
            "on Fig. 8 with the hinf-2026 weights (no integral action: W_s's DC weight dominates)."
        )
    if "certified_camera_latency_s" in j:
        lines.extend(format_sampled(j))
    return "\n".join(lines)


def latency_text(j: dict[str, Any]) -> str:
    c = j["certified_camera_latency_s"]
    if c is None:
        return "none: unstable even without latency"
    end = " (the sweep's end)" if c >= j["camera_latency_sweep_s"] else ""
    return f"{c * 1e3:.0f} ms{end}"


def format_sampled(j: dict[str, Any]) -> list[str]:
    """The sampled-data loop's certification, with the worst corner of each figure."""
    t = j["loop_timing"]
    w = j["worst"]

    def where(key: str) -> str:
        c = dict(w[key])
        c.pop("value")
        return _params_text(c)

    def ok(flag: object) -> str:
        return "yes" if flag else "NO"

    return [
        "Sampled-data loop as it runs (lifted multirate closed loop, full eq. (8) plant):",
        f"  chain: gateway {t['gateway_period_s'] * 1e3:g} ms, camera every "
        f"{t['camera_period_s'] * 1e3:g} ms with {t['camera_latency_s'] * 1e3:g} ms latency, "
        f"actuator latency {t['actuator_latency_s'] * 1e3:g} ms",
        f"  plants                 {j['sampled_plants_checked']} = 16 Table 1 corners x "
        f"{len(j['sampled_speeds_mps'])} speeds "
        f"({j['sampled_speeds_mps'][0]:g}..{j['sampled_speeds_mps'][-1]:g} m/s)",
        f"  stable, default chain  {ok(j['stable_sampled_default_chain'])} "
        f"(max spectral radius {j['max_spectral_radius']:.4f})",
        f"  certified camera latency {latency_text(j)} (stable at every plant for every "
        "latency up to it; required "
        f"{j['camera_latency_max_s'] * 1e3:g} ms: {ok(j['stable_to_camera_latency_max'])}); "
        f"worst at {where('certified_camera_latency_s')}",
        f"  min delay margin       {j['min_delay_margin_s'] * 1e3:.0f} ms at "
        f"{where('delay_margin_s')}",
        f"  min phase margin       {j['min_phase_margin_deg']:.1f} deg at "
        f"{where('phase_margin_deg')}",
        f"  min gain margin        {j['min_gain_margin_db']:.2f} dB at {where('gain_margin_db')}",
        f"  min damping ratio      {j['min_damping_ratio']:.3f} (all modes) at "
        f"{where('damping_ratio')}",
        f"  min damping, < 3 rad/s {j['min_damping_ratio_lane_keeping']:.3f} (lane-keeping "
        f"modes) at {where('damping_ratio_lane_keeping')}",
        f"  max crossover          {j['max_crossover_rad_s']:.2f} rad/s",
        "  (delay and gain margins exact on the lifted loop; the phase margin from its frequency "
        "response with the camera hold as its mean (1/N) sum z^-i)",
    ]
