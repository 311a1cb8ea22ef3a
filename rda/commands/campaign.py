"""``rda campaign``: the Monte-Carlo robustness campaign (rda/campaign.py)."""

from __future__ import annotations

import argparse
import textwrap
from pathlib import Path
from typing import Any

HELP = "Monte-Carlo robustness campaign over Table 1, the camera chain and the driver"


def _names(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def add_subparser(sub: Any) -> None:
    p = sub.add_parser(
        "campaign",
        help=HELP,
        description=textwrap.fill(
            "Simulate N vehicles per scenario and method, all at once as numpy arrays (the "
            "gateway's own control law, the plant exact at 1 kHz): the true plant sampled over "
            "Table 1 (a Latin hypercube of m, Iz, Cf, Cr, u, whose first 16 vehicles are moved "
            "to the 16 corners of the (m, Iz, Cf, Cr) box: every corner is run once N >= 16), "
            "the camera latency over 0..100 ms in whole 10 ms periods and "
            "its noise over 0..0.05 m (each vehicle its own noise seed), the driver's steering "
            "x0.8..1.2 in angle and x0.9..1.1 in time. Reports the departure rate with an exact "
            "(Clopper-Pearson) one-sided 95 % upper bound, the distributions of the correction "
            "before the driver's path is unsafe, of the residual correction and of the peak "
            "command against the actuator's authority, and the worst case as the 'rda simulate' "
            "command that replays it. Ctrl-C (or SIGTERM) stops and reports what was done, and so "
            "does a lost Dask cluster (then with exit status 2). --sensor sets the "
            "rest of the chain (camera rate, actuator latency and limits). The camera's "
            "latency, noise and seed are sampled per vehicle, unless --sensor sets one: then "
            "every vehicle has that value, and the rest is sampled as before.",
            width=88,
        ),
        epilog="examples:  rda campaign --n 10000 --scenario fig10 --method proposed\n"
        "           rda campaign --n 2000 --scenario fig9,fig10 --method proposed,none "
        "--plot out/campaign\n"
        "           rda campaign --n 100000 --scenario fig10 --scheduler tcp://10.0.0.5:8786",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--n", type=int, default=1000, help="vehicles per scenario and method (default 1000)"
    )
    p.add_argument(
        "--scenario",
        default="fig10",
        metavar="NAME[,NAME...]",
        help="scenarios, comma-separated (rda simulate --list; default fig10)",
    )
    p.add_argument(
        "--method",
        default="proposed",
        metavar="M[,M...]",
        help="methods: proposed, direct, indirect, none (default proposed)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    from vehicle_sim.sensors import add_sensor_argument

    add_sensor_argument(p)
    p.add_argument("--summary-json", type=Path, help="write the report as JSON")
    p.add_argument("--plot", type=Path, metavar="DIR", help="write histograms and scatters (PNG)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run the chunks on this Dask distributed scheduler (e.g. tcp://127.0.0.1:8786)",
    )
    p.add_argument("--workers", type=int, help="local worker processes (default: every core)")
    p.add_argument(
        "--chunk",
        type=int,
        help="vehicles per task (default: n / 4, within 16..2500; it depends on n alone, "
        "so local and Dask runs of one seed agree bit for bit)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from rda.campaign import run_campaign
    from rda.campaign_report import format_report, summarize_campaign
    from rda.outputs import check_output_folder, check_outputs, write_json, writing
    from vehicle_sim.sensors import parse_sensor

    chain = parse_sensor(args.sensor)
    scenarios, methods = _names(args.scenario), _names(args.method)
    check_outputs(summary_json=args.summary_json)  # before the campaign, not after it
    check_output_folder("--plot", args.plot)
    from rda.progress import Progress

    with Progress(not args.no_progress, "campaign", "vehicles") as update:
        res = run_campaign(
            args.n, scenarios, methods, args.seed, chain, args.workers, args.scheduler,
            args.chunk, update, fixed=_fixed(args.sensor),
        )  # fmt: skip
    rep = summarize_campaign(res)
    print(format_report(rep))
    if args.summary_json:
        args.summary_json.parent.mkdir(parents=True, exist_ok=True)
        write_json("--summary-json", args.summary_json, rep)
        print(f"summary written to {args.summary_json}")
    if args.plot:
        from rda.campaign_plots import plot_campaign

        with writing("--plot", args.plot):
            written = plot_campaign(res, args.plot)
        for path in written:
            print(f"plot written to {path}")
    if res.lost is not None:  # after what was done: the report above covers it
        from rda_base.errors import WorkerLostError

        raise WorkerLostError(f"{res.lost}; the report above covers the vehicles done before")
    return 128 + res.stop_signal if res.interrupted else 0  # 130 after Ctrl-C, 143 SIGTERM


def _fixed(sensor: list[str] | None) -> list[str]:
    """The sampled camera settings the user set with --sensor: fixed for every vehicle."""
    from rda.campaign import SAMPLED_CAMERA

    named = {item.partition("=")[0].strip() for item in sensor or []}
    return [name for name in SAMPLED_CAMERA if name in named]
