"""Benchmark: microseconds per SecOC sign and verify of one GatewayCorrection frame, and per
step of the other issue-9 building blocks. Prints figures; asserts nothing (shared machine).

    .venv/bin/python benchmarks/bench_secoc.py
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np

from dbc.e2e_state import E2EStateMachine, ProfileStatus
from dbc.secoc import Authenticator, SecOCReceiver, SecOCSender, pack_authentic
from gateway.limits import BatchLimiter, clamp

KEY = bytes(range(16))
DATA_IDS = tuple(range(0x50, 0x60))


def per_call_us(fn: Callable[[], object], number: int, repeat: int = 7) -> float:
    """Best-of-``repeat`` mean time of ``fn`` in microseconds (the least disturbed run)."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e6


def row(what: str, us: float, extra: str = "") -> None:
    print(f"{what:<36} {us:9.2f} us {extra}")


def batch_clamp_us(vehicles: int) -> float:
    batch = BatchLimiter(vehicles)
    rng = np.random.default_rng(0)
    cmd = rng.normal(0.0, 0.05, vehicles)
    prev = np.zeros(vehicles)
    speed = rng.uniform(15.0, 35.0, vehicles)
    return per_call_us(lambda: batch.clamp(cmd, prev, speed, 0.01), 200, repeat=5)


def main() -> None:
    n = 20_000
    auth = Authenticator(KEY)
    pdu = pack_authentic(3, True, math.radians(1.5), 42, DATA_IDS)
    sender = SecOCSender(auth)
    row("CMAC of one 14-byte message", per_call_us(lambda: auth.mac(pdu, 7), n))
    row("sign: secure one frame", per_call_us(lambda: sender.secure(pdu), n))

    stream = SecOCSender(auth)
    frames = iter([stream.secure(pdu) for _ in range(7 * n)])  # a new genuine frame per call
    receiver = SecOCReceiver(auth)
    row("verify: accept one genuine frame", per_call_us(lambda: receiver.verify(next(frames)), n))
    forged = bytes(SecOCSender(auth).secure(pdu)[:5]) + b"\x00\x00\x00"
    forger = SecOCReceiver(auth)
    row("verify: reject one forged frame", per_call_us(lambda: forger.verify(forged), n))
    row(
        "pack the authentic PDU (+ E2E CRC)",
        per_call_us(lambda: pack_authentic(3, True, 0.02, 42, DATA_IDS), n),
    )
    sm = E2EStateMachine()
    row("E2E state machine check", per_call_us(lambda: sm.check(ProfileStatus.OK), n))
    row("limits clamp, scalar", per_call_us(lambda: clamp(0.05, 0.0, 25.0, 0.01), n))
    for vehicles in (1000, 100_000):
        us = batch_clamp_us(vehicles)
        row(f"limits clamp, batch of {vehicles}", us, f"({1e3 * us / vehicles:.1f} ns a vehicle)")


if __name__ == "__main__":
    main()
