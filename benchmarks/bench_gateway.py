"""Benchmarks: the gateway's per-cycle cost, and how much faster than real time a lock-step run
goes. Prints figures and ratios; asserts nothing (the machine is shared and noisy).

    .venv/bin/python benchmarks/bench_gateway.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Codec,
    SteeringAngle,
    VehicleSpeed,
)
from dbc.e2e import Counter
from gateway.control_law import ControlLaw, LawConfig, Method
from gateway.controller import load_bank
from gateway.node import GatewayNode
from timing.clock import FakeClock


def per_call_us(fn: Callable[[], object], number: int, repeat: int = 7) -> float:
    """Best-of-``repeat`` mean time of ``fn`` in microseconds (the least disturbed run)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def gateway_cycle() -> dict[str, float]:
    codec = Codec.default()
    bank = load_bank()
    law = ControlLaw(bank, LawConfig(method=Method.PROPOSED))
    clock = FakeClock()
    node = GatewayNode(None, codec, law, clock, clock_mode="sync")
    counters = [Counter() for _ in range(4)]
    k = [0]

    def inputs(i: int) -> list:
        y = 4.0 + 0.5 * np.sin(0.01 * i)  # outside y_L: the controller works every cycle
        frames = (
            SteeringAngle(0.001),
            CameraLane(float(y), 45.0),
            VehicleSpeed(25.0),
            ActuatorStatus(-0.002, ActuatorState.ACTIVE),
        )
        return [codec.encode(f, c.next()) for f, c in zip(frames, counters, strict=True)]

    pre = [inputs(i) for i in range(1024)]

    def one_cycle() -> None:
        i = k[0]
        k[0] = i + 1
        t = i * 0.01
        for msg in pre[i % 1024]:
            node.on_frame(msg, t)
        node.cycle(t)

    frames = pre[0]
    decode = per_call_us(lambda: [codec.decode(m) for m in frames], 5000) / 4
    encode = per_call_us(lambda: codec.encode(SteeringAngle(0.001), 3), 20000)
    law2 = ControlLaw(bank, LawConfig(method=Method.PROPOSED))
    step = per_call_us(lambda: law2.step(4.2, 0.001, 0.0, 25.0), 20000)
    cycle = per_call_us(one_cycle, 5000)
    return {"cycle_us": cycle, "decode_us": decode, "encode_us": encode, "law_step_us": step}


def batch_law(n: int = 10_000, steps: int = 200) -> dict[str, float]:
    bank = load_bank()
    law = ControlLaw(bank, LawConfig(method=Method.PROPOSED), n=n)
    y = np.linspace(-6, 6, n)
    z = np.zeros(n)
    u = np.linspace(15, 35, n)
    law.step(y, z, z, u)
    t0 = time.perf_counter()
    for _ in range(steps):
        law.step(y, z, z, u)
    per_step = (time.perf_counter() - t0) / steps
    return {"batch_step_us": per_step * 1e6, "per_vehicle_ns": per_step / n * 1e9}


def lockstep_run() -> dict[str, float]:
    from rda.orchestrate import RunConfig, run
    from rda.wiring import NodePlan

    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for transport in ("virtual", "remote"):
            walls = []
            for i in range(3):
                cfg = RunConfig(
                    NodePlan(scenario="fig10"), transport, log_path=Path(tmp) / f"{i}.log"
                )
                walls.append(run(cfg).wall_time_s)
            out[f"{transport}_wall_s"] = statistics.median(walls)
            out[f"{transport}_realtime_factor"] = 15.0 / statistics.median(walls)
    return out


def main() -> None:
    g = gateway_cycle()
    print("gateway cycle (decode 4 inputs + E2E, control law, encode + E2E; no bus I/O)")
    print(f"  full cycle          {g['cycle_us']:8.1f} us   ({g['cycle_us'] / 1e4:.2%} of 10 ms)")
    print(f"  decode + E2E check  {g['decode_us']:8.1f} us per frame")
    print(f"  encode + E2E        {g['encode_us']:8.1f} us per frame")
    print(f"  control law step    {g['law_step_us']:8.1f} us (scalar)")
    b = batch_law()
    scalar_ns = g["law_step_us"] * 1e3
    print("batch control law (the same object, 10 000 vehicles)")
    print(
        f"  one step            {b['batch_step_us']:8.1f} us, {b['per_vehicle_ns']:.0f} ns/vehicle"
    )
    print(f"  speed-up over scalar loop: {scalar_ns / b['per_vehicle_ns']:.0f}x per vehicle")
    r = lockstep_run()
    print("lock-step run of fig10 (15 s simulated, median of 3, logger on)")
    for transport in ("virtual", "remote"):
        print(
            f"  {transport:8s} {r[transport + '_wall_s']:6.2f} s wall  "
            f"= {r[transport + '_realtime_factor']:.1f}x real time"
        )


if __name__ == "__main__":
    main()
