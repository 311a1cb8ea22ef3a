"""Fuzzing the gateway's input path: frames in, and a check of every frame that comes out.

:class:`GatewayHarness` wraps a :class:`gateway.node.GatewayNode` built without a bus, feeds it
frames (:meth:`~GatewayHarness.push`: ``on_frame``; :meth:`~GatewayHarness.sync`: the lock-step
stream ``on_sync_stream``) and runs its cycles, checking after each that the node

* raised nothing;
* sent exactly what it should: one GatewayCorrection per cycle, and a GatewayStatus after it on
  every ``status_every``-th cycle and otherwise only on a change of the mode or its reason
  since the last status, never within ``status_gap`` cycles of it; each E2E-good, the
  correction with a good SecOC MAC;
* commanded a finite ``delta_C`` within the output bound (:class:`OutputBound`: the gateway's
  hard caps, +-5 deg and 40 deg/s, from :mod:`gateway.limits`) and never moved it faster;
* and, tighter, kept the speed-scheduled limits of :mod:`gateway.limits` at the speed it used
  (the latched speed when VALID, else the strictest): a step of at most ``max_rate * dt``, and
  ``|delta_C|`` within the authority or a full step closer to it than the cycle before.

:class:`FrameSource` makes the frames for the benchmark (``benchmarks/fuzz_gateway.py``), fast
and repeatable, in the same classes as the hypothesis strategies of ``tests/test_fuzz_gateway.py``:
garbage on every ID and at random, any DLC 0..8, extended IDs, remote and error frames, CAN FD
frames of up to 64 bytes, and E2E-valid frames (the right CRC and the next counter) with
arbitrary raw signal values: out of range, the not-available patterns, undefined enums.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from typing import Final

import can

from dbc import e2e
from dbc.codec import (
    FRAME_TYPES,
    Codec,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SimSync,
)
from dbc.secoc import SecOCReceiver, VerifyStatus
from gateway import limits
from gateway.inputs import INPUT_TYPES
from gateway.node import GatewayNode

__all__ = ["FrameSource", "FuzzFinding", "GatewayHarness", "OutputBound"]

_CAN_FD_LENGTHS: Final = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


@dataclass(frozen=True)
class OutputBound:
    """The bound every correction must respect [rad, rad/s]."""

    max_angle_rad: float = limits.ACTUATOR_MAX_ANGLE_RAD
    max_rate_rad_s: float = limits.ACTUATOR_MAX_RATE_RAD_S

    @classmethod
    def of(cls, node: GatewayNode) -> OutputBound:
        """The hard caps of the gateway's own limits (its mode machine's
        :class:`gateway.limits.SteeringLimits`)."""
        own = node.ecu.machine.config.limits
        return cls(own.actuator_max_angle_rad, own.actuator_max_rate_rad_s)


@dataclass(frozen=True)
class FuzzFinding:
    """One violation: what was wrong, at which cycle."""

    cycle: int
    what: str


@dataclass
class GatewayHarness:
    """A gateway under fuzzing, and the check of its output (see the module docstring)."""

    node: GatewayNode
    bound: OutputBound = field(default_factory=OutputBound)
    #: violations seen so far (:meth:`check` raises on the first one if ``strict``)
    findings: list[FuzzFinding] = field(default_factory=list)
    strict: bool = True
    #: 1e-9 rad of slack for the wire's rounding
    tolerance_rad: float = 1e-9
    cycles: int = 0
    frames_in: int = 0

    def __post_init__(self) -> None:
        codec = self.node.codec
        self._codec = codec
        self._correction_id = codec.frame_id(GatewayCorrection)
        self._status_id = codec.frame_id(GatewayStatus)
        self._secoc = SecOCReceiver(self.node.secoc.authenticator)
        self.last_rad = 0.0
        self._last_own_rad = 0.0
        self._pending: list[can.Message] = []
        #: the (mode, reason) of the last GatewayStatus out, and the cycle it went out in
        self._last_status: tuple[GatewayMode, ModeReason] | None = None
        self._last_status_cycle = -(1 << 30)

    @classmethod
    def build(cls, codec: Codec | None = None, strict: bool = True) -> GatewayHarness:
        """A default gateway (the ``proposed`` law, the packaged bank, a development key)."""
        import warnings

        from gateway.node import build_gateway
        from timing.clock import FakeClock

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the development key's warning
            node = build_gateway(None, codec or Codec.default(), clock=FakeClock())
        return cls(node, OutputBound.of(node), strict=strict)

    # ------------------------------------------------------------------ driving
    def push(self, msg: can.Message, t_s: float) -> None:
        """One frame into ``on_frame`` at node time ``t_s``."""
        self.frames_in += 1
        self.node.on_frame(msg, t_s)

    def cycle(self, now_s: float) -> list[can.Message]:
        """One control cycle (the wall-clock path), checked."""
        expect_status = self.node.cycles % self.node.status_every == 0
        out = self.node.cycle(now_s)
        self.check(out, expect_status)
        return out

    def sync(self, msg: can.Message) -> list[can.Message] | None:
        """One frame into the lock-step stream ``on_sync_stream``; a cycle's output is checked."""
        self.frames_in += 1
        expect_status = self.node.cycles % self.node.status_every == 0
        out = self.node.on_sync_stream(msg, self._pending)
        if out is not None:
            self.check(out, expect_status, answer_last=True)
        return out

    # ------------------------------------------------------------------ checking
    def _find(self, what: str) -> None:
        finding = FuzzFinding(self.cycles, what)
        self.findings.append(finding)
        if self.strict:
            raise AssertionError(f"cycle {finding.cycle}: {finding.what}")

    def check(self, out: list[can.Message], expect_status: bool, answer_last: bool = False) -> None:
        """Check one cycle's frames (see the module docstring); ``expect_status``: the cyclic
        GatewayStatus is due; ``answer_last``: the lock-step order, GatewayCorrection after
        the status (the wall-clock cycle sends it first)."""
        cycle = self.cycles
        self.cycles += 1
        ids = [m.arbitration_id for m in out]
        with_status = [self._correction_id, self._status_id]
        if answer_last:
            with_status.reverse()
        if ids != with_status and (expect_status or ids != [self._correction_id]):
            self._find(f"sent IDs {[hex(i) for i in ids]}, expected {[hex(i) for i in with_status]}"
                       + ("" if expect_status else " or the correction alone"))  # fmt: skip
            return
        for msg in out:
            decoded = self._codec.decode(msg)
            if decoded is None or not decoded.ok:
                self._find(f"sent a frame that fails its own E2E check: {msg}")
                return
        correction = out[-1] if answer_last else out[0]
        if len(out) == 2:
            self._check_status(out[0] if answer_last else out[1], cycle, expect_status)
        if self._secoc.verify(bytes(correction.data)) is not VerifyStatus.OK:
            self._find("sent a GatewayCorrection whose SecOC MAC or freshness is wrong")
        decoded = self._codec.decode(correction)
        assert decoded is not None and isinstance(decoded.frame, GatewayCorrection)
        angle = decoded.frame.delta_correction_rad
        if not math.isfinite(angle):
            self._find(f"commanded a non-finite angle {angle!r}")
            return
        bound = self.bound
        if abs(angle) > bound.max_angle_rad + self.tolerance_rad:
            self._find(
                f"|delta_C| = {math.degrees(abs(angle)):.3f} deg, above the bound "
                f"{math.degrees(bound.max_angle_rad):.3f} deg"
            )
        rate = abs(angle - self.last_rad) / self.node.period_s
        if rate > bound.max_rate_rad_s + self.tolerance_rad / self.node.period_s:
            self._find(
                f"delta_C moved {math.degrees(self.last_rad):.3f} -> "
                f"{math.degrees(angle):.3f} deg in one cycle: {math.degrees(rate):.0f} deg/s, "
                f"above the bound {math.degrees(bound.max_rate_rad_s):.0f} deg/s"
            )
        self.last_rad = angle
        self._check_scheduled()

    def _check_status(self, msg: can.Message, cycle: int, cyclic: bool) -> None:
        """A spontaneous GatewayStatus only for a change, and not within the gap."""
        decoded = self._codec.decode(msg)
        assert decoded is not None and isinstance(decoded.frame, GatewayStatus)
        now = (decoded.frame.mode, decoded.frame.reason)
        if not cyclic:
            if now == self._last_status:
                self._find(f"a spontaneous GatewayStatus without a change: {now}")
            gap = cycle - self._last_status_cycle
            if gap < self.node.status_gap:
                self._find(f"a spontaneous GatewayStatus {gap} cycles after the last one, "
                           f"under the gap {self.node.status_gap}")  # fmt: skip
        self._last_status = now
        self._last_status_cycle = cycle

    def _check_scheduled(self) -> None:
        """The speed-scheduled limits, on the gateway's own (unrounded) output."""
        last = self.node.ecu.last
        if last is None:
            return
        own = self.node.ecu.machine.config.limits
        speed = last.limit_speed_mps
        out = last.correction_rad
        step = limits.max_rate_rad_s(speed, own) * self.node.period_s
        authority = limits.max_angle_rad(speed, own)
        if abs(out - self._last_own_rad) > step + 1e-12:
            self._find(
                f"delta_C stepped {math.degrees(out - self._last_own_rad):+.4f} deg, more than "
                f"the rate limit allows at {speed:g} m/s ({math.degrees(step):.4f} deg)"
            )
        if abs(out) > max(authority, abs(self._last_own_rad) - step) + 1e-12:
            self._find(
                f"|delta_C| = {math.degrees(abs(out)):.4f} deg, beyond the authority "
                f"{math.degrees(authority):.4f} deg at {speed:g} m/s and not a full step closer"
            )
        self._last_own_rad = out


class FrameSource:
    """Random frames for the gateway's input path, repeatable from ``seed``.

    Half of them are E2E-valid input frames with arbitrary raw payloads and the next alive
    counter (so they pass E2E and reach the law); the rest are garbage of every other kind.
    """

    def __init__(self, codec: Codec, seed: int = 0) -> None:
        self.codec = codec
        self.rng = random.Random(seed)
        self.known_ids = [codec.frame_id(t) for t in FRAME_TYPES]
        self.input_ids = [codec.frame_id(t) for t in INPUT_TYPES]
        self._data_ids = {codec.frame_id(t): codec.data_ids(t) for t in FRAME_TYPES}
        self._counters = {fid: e2e.Counter() for fid in self.known_ids}
        self.sync_id = codec.frame_id(SimSync)
        self.sync_cycle = 0

    def valid_input(self) -> can.Message:
        """An E2E-valid input frame (next counter, right CRC) with random signal bits."""
        fid = self.rng.choice(self.input_ids)
        return self.e2e_valid(fid, bytearray(self.rng.randbytes(8)))

    def e2e_valid(self, fid: int, payload: bytearray) -> can.Message:
        payload[1] = (payload[1] & 0xF0) | self._counters[fid].next()
        e2e.protect(payload, self._data_ids[fid])
        return can.Message(arbitration_id=fid, data=payload, is_extended_id=False)

    def sync(self) -> can.Message:
        """The next SimSync (E2E-valid, cycle + 1; now and then a jump or a restart)."""
        r = self.rng.random()
        if r < 0.01:
            self.sync_cycle = 0  # the simulator started over
        elif r < 0.02:
            self.sync_cycle += self.rng.randint(2, 300)  # syncs were lost
        else:
            self.sync_cycle += 1
        payload = bytearray(8)
        payload[2:6] = (self.sync_cycle & 0xFFFFFFFF).to_bytes(4, "little")
        return self.e2e_valid(self.sync_id, payload)

    def garbage(self) -> can.Message:
        """Anything else: any ID, DLC, extended, remote, error and CAN FD frames."""
        rng = self.rng
        kind = rng.randrange(7)
        fid = rng.choice(self.known_ids) if rng.random() < 0.6 else rng.randrange(0x800)
        if kind == 0:  # a known or random ID, any DLC 0..8
            dlc = rng.randint(0, 8)
            return can.Message(arbitration_id=fid, data=rng.randbytes(dlc), is_extended_id=False)
        if kind == 1:  # extended ID, possibly numerically one of ours
            xid = fid if rng.random() < 0.5 else rng.randrange(1 << 29)
            return can.Message(arbitration_id=xid, data=rng.randbytes(8), is_extended_id=True)
        if kind == 2:  # remote frame
            return can.Message(
                arbitration_id=fid, is_remote_frame=True, dlc=rng.randint(0, 8),
                is_extended_id=False,
            )  # fmt: skip
        if kind == 3:  # error frame
            return can.Message(arbitration_id=fid, is_error_frame=True, data=rng.randbytes(8))
        if kind == 4:  # CAN FD, up to 64 bytes
            n = rng.choice(_CAN_FD_LENGTHS)
            return can.Message(
                arbitration_id=fid, data=rng.randbytes(n), is_fd=True, is_extended_id=False
            )
        if kind == 5:  # the right length, a wrong CRC or counter, on an input
            payload = bytearray(rng.randbytes(8))
            return can.Message(
                arbitration_id=rng.choice(self.input_ids), data=payload, is_extended_id=False
            )
        # a valid E2E frame on a known non-input ID (a SimSync among them: a random cycle)
        return self.e2e_valid(rng.choice(self.known_ids), bytearray(rng.randbytes(8)))

    def next(self) -> can.Message:
        return self.valid_input() if self.rng.random() < 0.5 else self.garbage()
