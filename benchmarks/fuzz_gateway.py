"""Fuzz the gateway's input path at volume, and print frames per second.

    .venv/bin/python benchmarks/fuzz_gateway.py --frames 100000 [--seed 0] [--path both]

Random frames (:class:`rda.fuzz.FrameSource`: garbage on every ID, any DLC, extended, remote,
error and CAN FD frames, and E2E-valid input frames with arbitrary raw values) go into the
gateway through ``on_frame`` + ``cycle`` (the wall-clock path, a cycle every 4 frames) and through
``on_sync_stream`` (lock step, a SimSync every 4 frames). Every cycle's output is checked
(:class:`rda.fuzz.GatewayHarness`: the gateway's hard caps and its speed-scheduled limits).
Exit status 1 if anything raised or any output broke a limit; the first findings are
printed. The ordinary test suite runs a bounded number of the same checks with hypothesis
(tests/test_fuzz_gateway.py).
"""

from __future__ import annotations

import argparse
import collections
import sys
import time

from dbc.codec import Codec
from rda.fuzz import FrameSource, GatewayHarness
from timing import GATEWAY_PERIOD_S

FRAMES_PER_CYCLE = 4


def fuzz_wall(frames: int, seed: int) -> GatewayHarness:
    codec = Codec.default()
    harness = GatewayHarness.build(codec, strict=False)
    source = FrameSource(codec, seed)
    t_s = 0.0
    for i in range(frames):
        harness.push(source.next(), t_s)
        if i % FRAMES_PER_CYCLE == FRAMES_PER_CYCLE - 1:
            harness.cycle(t_s)
            t_s += GATEWAY_PERIOD_S
    return harness


def fuzz_sync(frames: int, seed: int) -> GatewayHarness:
    codec = Codec.default()
    harness = GatewayHarness.build(codec, strict=False)
    source = FrameSource(codec, seed + 1)
    for i in range(frames):
        msg = source.sync() if i % FRAMES_PER_CYCLE == FRAMES_PER_CYCLE - 1 else source.next()
        harness.sync(msg)
    return harness


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=100_000, help="frames per path")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--path", choices=("wall", "sync", "both"), default="both")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error(f"expected --frames >= 1, but got {args.frames}")
    status = 0
    paths = ("wall", "sync") if args.path == "both" else (args.path,)
    for path in paths:
        run = fuzz_wall if path == "wall" else fuzz_sync
        t0 = time.perf_counter()
        try:
            harness = run(args.frames, args.seed)
        except Exception as exc:  # the finding this tool exists for: report, exit 1
            print(f"{path}: the gateway raised {type(exc).__name__}: {exc}")
            status = 1
            continue
        wall_s = time.perf_counter() - t0
        kinds = collections.Counter(f.what.split(":")[0].split(" ")[0] for f in harness.findings)
        print(
            f"{path:4s}: {harness.frames_in} frames, {harness.cycles} cycles in {wall_s:.2f} s: "
            f"{harness.frames_in / wall_s:,.0f} frames/s; findings: {len(harness.findings)}"
            + (f" {dict(kinds)}" if kinds else "")
        )
        for finding in harness.findings[:3]:
            print(f"      cycle {finding.cycle}: {finding.what}")
        if harness.findings:
            status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
