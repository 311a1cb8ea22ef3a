"""What each injected fault did, decoded from the run's candump log alone.

Per fault window ``[START, END)`` (an open window ends with the run) the report looks at the
cycles from ``START`` to ``END`` + :data:`AFTER_S` (to see the recovery) and gives:

``gateway``
    its mode sequence (GatewayStatus, 10 Hz and at once on a change of mode or reason;
    consecutive repeats merged; from the last status before the fault; ``modes_with_reasons``
    the same with each status's reason code), the fault bits it raised, how many cycles had no
    genuine answer or an inactive one, and ``first_reaction_s``: simulated time from START to
    the first cycle in which it reacted (a correction with ``GWC_Active = 0`` or none at all,
    or a status whose mode or fault bits differ from the last one before START); None if it
    never did. This is the reaction as a bus monitor sees it: a gateway that leaves ACTIVE
    fades its correction out with ``GWC_Active`` still 1, so the change shows in the
    GatewayStatus it sends on the change, at most 20 ms (GenMsgDelayTime) after the status
    before; new fault bits alone wait for the next cyclic one (100 ms);
``actuator``
    its state sequence (ActuatorStatus, every cycle), the largest applied angle, and the time
    from START to its first TIMEOUT_ZERO;
``output``
    the largest genuine ``|delta_C|`` over the same cycles and its largest rate between
    consecutive cycles, the step into the first one included (deg, deg/s);
``road``
    the largest ``|y_cg|`` (SimTruth) in the window and whether it stayed inside the road
    border (vehicle_model/highway.py).

Genuine corrections are told from forged and replayed ones the way the actuator does: by their
SecOC MAC and freshness (:class:`dbc.secoc.SecOCReceiver`, the run's key). The answer of cycle
``k`` is the first genuine correction after ``SimSync(k)`` carrying ``k mod 256``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import can

from dbc.codec import (
    ActuatorState,
    ActuatorStatus,
    Codec,
    Decoded,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SimSync,
    SimTruth,
)
from dbc.lockstep import answers, first_cycle_at
from dbc.secoc import Authenticator, SecOCReceiver, VerifyStatus
from rda.logs import decode_frames
from rda_base.units import DEG_PER_RAD
from timing import GATEWAY_PERIOD_S
from vehicle_model.highway import HIGHWAY
from vehicle_sim.faults import FaultWindow

__all__ = ["AFTER_S", "CycleLog", "fault_summary", "format_fault_summary", "read_cycles"]

#: how long after a fault's end its effects are still looked at [s, simulated]
AFTER_S: Final = 0.5
_VEHICLE_IDS: Final = ("SteeringAngle", "CameraLane", "VehicleSpeed", "ActuatorStatus", "SimTruth")


@dataclass
class CycleLog:
    """A lock-step log by cycle: what each cycle's genuine answer, status, actuator and truth
    were. Cycle ``k`` holds the vehicle frames sent before ``SimSync(k)`` and the gateway's
    frames after it."""

    period_s: float = GATEWAY_PERIOD_S
    #: cycle -> (delta_C [rad], active) of the genuine answer
    answers: dict[int, tuple[float, bool]] = field(default_factory=dict)
    #: (cycle, mode, fault bits) of every genuine GatewayStatus
    #: (cycle, mode, fault bits, reason) of every GatewayStatus
    statuses: list[tuple[int, GatewayMode, int, ModeReason]] = field(default_factory=list)
    #: cycle -> (state, applied angle [rad])
    actuator: dict[int, tuple[ActuatorState, float]] = field(default_factory=dict)
    #: cycle -> y_cg [m]
    y_cg: dict[int, float] = field(default_factory=dict)
    last_cycle: int = 0
    #: SecOC verdicts of every GatewayCorrection in the log
    secoc: dict[str, int] = field(default_factory=dict)


def read_cycles(
    frames: Sequence[can.Message],
    codec: Codec,
    key: bytes,
    decoded: Sequence[Decoded | None] | None = None,
) -> CycleLog:
    """Sort a lock-step log into cycles (see :class:`CycleLog`). ``decoded`` is
    :func:`rda.logs.decode_frames` of ``frames``, if the caller has it already."""
    out = CycleLog()
    receiver = SecOCReceiver(Authenticator(key))
    vehicle_ids = {codec.frame_id(t) for t in _types(_VEHICLE_IDS)}
    correction_id = codec.frame_id(GatewayCorrection)
    k: int | None = None
    answered = True
    last_words = False
    pending: list[Any] = []  # vehicle frames: they belong to the next SimSync's cycle
    secured = codec.secured(GatewayCorrection)
    for msg, dec in zip(frames, decode_frames(frames, codec, decoded), strict=True):
        if dec is None:
            continue
        if msg.arbitration_id == correction_id and secured:
            status = receiver.verify(bytes(msg.data))
            if status is not VerifyStatus.OK:
                continue
        if not dec.ok or dec.frame is None:
            continue
        frame = dec.frame
        if msg.arbitration_id in vehicle_ids:
            pending.append(frame)
            continue
        if isinstance(frame, SimSync):
            k = frame.cycle
            answered = False
            out.last_cycle = max(out.last_cycle, k)
            for early in pending:
                if isinstance(early, ActuatorStatus):
                    out.actuator[k] = (early.state, early.delta_applied_rad)
                elif isinstance(early, SimTruth):
                    out.y_cg[k] = early.y_cg_m
            pending.clear()
        elif k is None:
            continue
        elif isinstance(frame, GatewayCorrection):
            if not answered and answers(frame.sync_cycle, k):
                out.answers[k] = (frame.delta_correction_rad, frame.active)
                answered = True
            else:  # answers nothing: a gateway's last words (its status OFF follows)
                last_words = not frame.active
        elif isinstance(frame, GatewayStatus):
            if last_words and frame.mode is GatewayMode.OFF:
                last_words = False
                continue  # a shutdown at the end of the run, not a reaction to a fault
            out.statuses.append((k, frame.mode, int(frame.faults), frame.reason))
    out.secoc = {s.value: n for s, n in receiver.counts.items() if n}
    return out


def _types(names: Sequence[str]) -> list[type]:
    from dbc.codec import FRAME_TYPES

    return [t for t in FRAME_TYPES if t.__name__ in names]


def _runs(values: Sequence[str]) -> list[str]:
    out: list[str] = []
    for v in values:
        if not out or out[-1] != v:
            out.append(v)
    return out


def _with_reason(mode: GatewayMode, reason: ModeReason) -> str:
    """``DEGRADED (CAMERA_MISSING)``; ACTIVE's NONE and OFF's DISABLED go without."""
    plain = (mode is GatewayMode.ACTIVE and reason is ModeReason.NONE) or (
        mode is GatewayMode.OFF and reason is ModeReason.DISABLED
    )
    return mode.name if plain else f"{mode.name} ({reason.name})"


def _fault_names(bits: int) -> list[str]:
    from dbc.codec import Faults

    return [f.name for f in Faults if f.value and bits & f.value and f.name]


def fault_summary(cycles: CycleLog, windows: Sequence[FaultWindow]) -> list[dict[str, Any]]:
    """One row per fault window (see the module docstring)."""
    rows = []
    dt = cycles.period_s
    for window in windows:
        k0 = first_cycle_at(window.start_s, dt)
        end_s = min(window.end_s, (cycles.last_cycle + 1) * dt)
        k_end = first_cycle_at(end_s, dt)  # the first cycle after the window
        k_obs = min(cycles.last_cycle, k_end - 1 + round(AFTER_S / dt))
        before = [s for s in cycles.statuses if s[0] < k0]
        ref = before[-1:]  # the last status before the fault, if any
        ref_mode, ref_bits = (ref[0][1], ref[0][2]) if ref else (None, 0)
        seen = [s for s in cycles.statuses if k0 <= s[0] <= k_obs]
        modes = _runs([s[1].name for s in ref + seen])
        reasons = _runs([_with_reason(s[1], s[3]) for s in ref + seen])
        bits = 0
        for _, _, b, _ in seen:
            bits |= b
        reaction: int | None = None
        missing = inactive = 0
        for k in range(k0, k_obs + 1):
            answer = cycles.answers.get(k)
            if answer is None:
                missing += 1
            elif not answer[1]:
                inactive += 1
            if reaction is None and (answer is None or not answer[1]):
                reaction = k
        for k, mode, b, _ in seen:
            if (mode != ref_mode or b != ref_bits) and (reaction is None or k < reaction):
                reaction = k
        # the bound covers the fault and its recovery, and the step into the first cycle
        span = range(max(0, k0 - 1), k_obs + 1)
        angles = [cycles.answers[k][0] if k in cycles.answers else None for k in span]
        present = [a for a in angles[1:] if a is not None]
        rates = [
            abs(b - a) / dt
            for a, b in itertools.pairwise(angles)
            if a is not None and b is not None
        ]
        states = [cycles.actuator[k] for k in range(k0, k_obs + 1) if k in cycles.actuator]
        timeout_k = next(
            (
                k
                for k in range(k0, k_obs + 1)
                if k in cycles.actuator and cycles.actuator[k][0] is ActuatorState.TIMEOUT_ZERO
            ),
            None,
        )
        y = [abs(cycles.y_cg[k]) for k in range(k0, k_obs + 1) if k in cycles.y_cg]
        y_max = max(y, default=math.nan)
        rows.append(
            {
                "fault": window.text,
                "kind": window.kind,
                "start_s": window.start_s,
                "end_s": end_s,
                "gateway": {
                    "modes": modes,
                    "modes_with_reasons": reasons,
                    "fault_bits": _fault_names(bits),
                    "first_reaction_s": None if reaction is None else (reaction - k0) * dt,
                    "cycles_without_answer": missing,
                    "cycles_inactive": inactive,
                },
                "actuator": {
                    "states": _runs([s.name for s, _ in states]),
                    "max_abs_applied_deg": max((abs(a) for _, a in states), default=0.0)
                    * DEG_PER_RAD,
                    "first_timeout_zero_s": None if timeout_k is None else (timeout_k - k0) * dt,
                },
                "output": {
                    "max_abs_correction_deg": max((abs(a) for a in present), default=0.0)
                    * DEG_PER_RAD,
                    "max_rate_deg_s": max(rates, default=0.0) * DEG_PER_RAD,
                },
                "road": {
                    "max_abs_y_cg_m": y_max,
                    "on_road": bool(y_max <= HIGHWAY.road_border_m),
                },
            }
        )
    return rows


def format_fault_summary(rows: Sequence[dict[str, Any]]) -> str:
    """The fault rows as a few lines each, for ``rda run``'s printed summary."""
    lines = ["faults injected:"]
    for r in rows:
        g, a, o, road = r["gateway"], r["actuator"], r["output"], r["road"]
        react = g["first_reaction_s"]
        timeout = a["first_timeout_zero_s"]
        lines += [
            f"  {r['fault']}  [{r['start_s']:g}, {r['end_s']:g}) s",
            f"    gateway : {' > '.join(g['modes_with_reasons']) or '-'}; faults "
            f"{','.join(g['fault_bits']) or 'none'}; reacted "
            + ("never" if react is None else f"after {react * 1e3:.0f} ms")
            + f"; {g['cycles_without_answer']} cycles unanswered, {g['cycles_inactive']} inactive",
            f"    actuator: {' > '.join(a['states']) or '-'}; max applied "
            f"{a['max_abs_applied_deg']:.3f} deg"
            + ("" if timeout is None else f"; TIMEOUT_ZERO after {timeout * 1e3:.0f} ms"),
            f"    output  : max |delta_C| {o['max_abs_correction_deg']:.3f} deg, max rate "
            f"{o['max_rate_deg_s']:.1f} deg/s",
            f"    road    : max |y_cg| {road['max_abs_y_cg_m']:.2f} m, "
            + ("on the road" if road["on_road"] else "LEFT THE ROAD"),
        ]
    return "\n".join(lines)
