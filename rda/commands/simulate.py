"""``rda simulate``: the offline closed loop, no bus."""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path
from typing import Any

from rda.choices import method_names
from rda_base.errors import UsageError

HELP = "offline closed-loop simulation of a scenario (no bus)"


def parse_params(items: list[str] | None) -> Any:
    from vehicle_model.params import params_with_overrides

    return params_with_overrides(items or [])


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help=HELP,
        description=textwrap.fill(
            "Simulate a scenario in closed loop: the truth plant at 1 kHz, the control law at "
            "the gateway rate with zero-order hold, a 25 Hz camera, the steering actuator, and "
            "a shadow plant driven by the driver alone (the driver's true desired path).",
            width=88,
        ),
        epilog="examples:  rda simulate --list\n"
        "           rda simulate --scenario fig10 --method proposed --plot fig10.png\n"
        "           rda simulate --compare fig10 --plot fig10-compare.png",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--list", action="store_true", help="list the scenarios and exit")
    p.add_argument("--scenario", default="fig10", help="scenario name (see --list)")
    p.add_argument(
        "--profile", type=Path, help="CSV steering profile (t_s,delta_driver_rad) instead"
    )
    p.add_argument("--method", choices=method_names(), default="proposed", help="how y_d is made")
    p.add_argument(
        "--compare",
        metavar="SCENARIO",
        help="run proposed, direct and indirect on SCENARIO and plot them together",
    )
    p.add_argument(
        "--param",
        action="append",
        metavar="NAME=VALUE",
        help="override a TRUE plant parameter (m, Iz, Cf, Cr, a, b, u, x_la); repeatable. "
        "The estimator keeps the nominal model, as in the paper",
    )
    p.add_argument(
        "--plant",
        choices=["linear", "nonlinear"],
        default="linear",
        help="truth plant: eq. (8) or the eq. (3) kinematics (default linear)",
    )
    from vehicle_sim.sensors import add_sensor_argument

    add_sensor_argument(p)
    p.add_argument("--duration", type=float, help="override the scenario duration [s]")
    p.add_argument(
        "--driver-gain",
        type=float,
        default=1.0,
        metavar="G",
        help="scale the scenario's steering angle by G (rda campaign's driver variation)",
    )
    p.add_argument(
        "--driver-time-scale",
        type=float,
        default=1.0,
        metavar="S",
        help="stretch the scenario's steering in time by S (S > 1: slower)",
    )
    p.add_argument(
        "--controller",
        type=Path,
        help="controller JSON, or a packaged bank's name: leadlag (the default), hinf-2026",
    )
    p.add_argument(
        "--compare-with",
        default="hinf-2026",
        metavar="CONTROLLER",
        help="--compare also runs 'proposed' with this controller (a JSON or a packaged name; "
        "default hinf-2026, the bank packaged before the camera latency was designed for); "
        "'none' to leave it out",
    )
    p.add_argument("--csv", type=Path, help="write the time series (SI units) to this CSV")
    p.add_argument("--summary-json", type=Path, help="write the summary metrics as JSON")
    p.add_argument("--plot", type=Path, help="write a Fig. 10-style PNG plot")
    p.set_defaults(func=run)


#: the driver's variations ``rda simulate`` takes (the campaign samples x0.8..1.2, x0.9..1.1)
MAX_DRIVER_GAIN = 10.0
MAX_DRIVER_TIME_SCALE = 10.0


def run(args: argparse.Namespace) -> int:
    from dbc.codec import Codec
    from gateway.node import checked_bank
    from rda.simulation import simulate
    from vehicle_sim.driver import load_profile
    from vehicle_sim.scenarios import SCENARIOS, get_scenario, profile_scenario

    if args.list:
        width = max(len(n) for n in SCENARIOS)
        for name, sc in SCENARIOS.items():
            tag = "dangerous" if sc.dangerous else "safe"
            print(f"{name:<{width}}  {sc.duration_s:4g} s  {tag:9}  {sc.summary}")
        return 0
    from rda.outputs import check_outputs, write_json, writing
    from vehicle_sim.sensors import parse_sensor

    params = parse_params(args.param)
    sensors = parse_sensor(args.sensor)
    check_outputs(csv=args.csv, summary_json=args.summary_json, plot=args.plot)
    bank = checked_bank(Codec.default(), args.controller)  # as the gateway node checks it
    if args.profile and args.compare:  # each names the drive: --compare was ignored
        raise UsageError(
            "--profile and --compare each choose the drive to simulate; expected one of them"
        )
    if not 0.0 <= args.driver_gain <= MAX_DRIVER_GAIN:
        raise UsageError(
            f"expected --driver-gain in [0, {MAX_DRIVER_GAIN:g}], but got {args.driver_gain:g}"
        )
    if not 1.0 / MAX_DRIVER_TIME_SCALE <= args.driver_time_scale <= MAX_DRIVER_TIME_SCALE:
        raise UsageError(
            f"expected --driver-time-scale in [{1.0 / MAX_DRIVER_TIME_SCALE:g}, "
            f"{MAX_DRIVER_TIME_SCALE:g}], but got {args.driver_time_scale:g}"
        )
    if args.profile:
        scenario = profile_scenario(load_profile(args.profile), args.duration)
    else:
        scenario = get_scenario(args.compare or args.scenario)
    if args.driver_gain != 1.0 or args.driver_time_scale != 1.0:
        import dataclasses

        from vehicle_sim.driver import ScaledDriver

        driver = ScaledDriver(scenario.driver, args.driver_gain, args.driver_time_scale)
        scenario = dataclasses.replace(scenario, driver=driver)
    methods = ["proposed", "direct", "indirect"] if args.compare else [args.method]
    results = {
        m: simulate(
            scenario, m, params, bank, plant=args.plant, duration_s=args.duration, sensors=sensors
        )
        for m in methods
    }
    if args.compare and args.compare_with != "none":
        other = checked_bank(Codec.default(), args.compare_with)
        results[f"proposed, {other.variant}"] = simulate(
            scenario, "proposed", params, other, args.plant, duration_s=args.duration,
            sensors=sensors,
        )  # fmt: skip
    for _m, res in results.items():
        print(format_summary(res.summary))
    main = results[methods[0]]
    if args.csv:
        with writing("--csv", args.csv):
            main.trace.write_csv(args.csv)
    if args.summary_json:
        payload = {m: r.summary for m, r in results.items()} if args.compare else main.summary
        write_json("--summary-json", args.summary_json, payload)
    if args.plot:
        from rda.plots import plot_traces

        labels = {m: (f"{m}, {bank.variant}" if m in methods else m) for m in results}
        with writing("--plot", args.plot):
            plot_traces(
                {labels[m]: r.trace for m, r in results.items()},
                args.plot,
                title=f"{scenario.name}: {scenario.summary}\n{format_chain(sensors)}",
            )
        print(f"plot written to {args.plot}")
    return 0


def format_chain(chain: Any) -> str:
    """One line: the sensor chain of a run."""
    noise = f", noise {chain.camera_noise_m:g} m" if chain.camera_noise_m > 0 else ""
    return (
        f"camera {chain.camera_rate_hz:g} Hz, latency {chain.camera_latency_s * 1e3:g} ms{noise}; "
        f"actuator latency {chain.actuator_latency_s * 1e3:g} ms"
    )


def format_summary(s: dict[str, Any]) -> str:
    deg = 57.29577951308232
    verdict = "LEFT THE ROAD" if s["departed"] else "stayed on the road"
    unsafe = s["first_unsafe_s"]
    return (
        f"{s['scenario']} / {s['method']} ({s.get('controller', '?')}): {verdict} "
        f"(max |y_cg| {s['max_abs_y_cg_m']:.2f} m, border {s['road_border_m']:.2f} m)\n"
        f"  max |y_la| {s['max_abs_y_la_m']:.2f} m (y_L {s['y_L_m']:.2f} m); "
        f"max |delta_C| {s['max_abs_correction_rad'] * deg:.3f} deg; "
        f"residual {s['residual_correction_rad'] * deg:.4f} deg\n"
        f"  driver's path first unsafe at {'never' if unsafe is None else f'{unsafe:.2f} s'}; "
        f"|delta_C| before that {s['correction_before_first_unsafe_rad'] * deg:.4f} deg; "
        f"acting for {s['intervention_time_s']:.2f} s; wall time {s['wall_time_s'] * 1e3:.0f} ms"
    )

