"""``rda run --inject SPEC``: every fault a run can inject, and who injects it.

One grammar for all (defined in :mod:`vehicle_sim.faults`)::

    KIND@START[-END][:KEY=VALUE[,KEY=VALUE...]]     START, END: simulated seconds

Who does what:

* the car's sensors (:data:`vehicle_sim.faults.SENSOR_KINDS`): applied by the vehicle node;
* an attacker, a third participant on the bus driven by the SimSync frames it sees
  (:data:`ATTACKER_KINDS`, :mod:`rda.attacker`);
* the gateway's process (:data:`LIFECYCLE_KINDS`): killed and restarted by the orchestrator
  (:mod:`rda.lifecycle`). ``gateway-kill@T1-T2`` is ``gateway-kill@T1`` plus
  ``gateway-restart@T2``. ``gateway-stall@T1-T2`` is given to both nodes
  (:attr:`FaultPlan.stalls_s`, :class:`dbc.lockstep.Stalls`): the gateway stops over the
  window as a process stopped and continued, and the car does not wait for its answers there.
"""

from __future__ import annotations

import itertools
import math
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Final

from rda_base.errors import FaultSpecError
from vehicle_sim.faults import SENSOR_KINDS, FaultWindow, SensorFault, parse_window, sensor_fault

__all__ = [
    "ALL_KINDS",
    "ATTACKER_KINDS",
    "LIFECYCLE_KINDS",
    "FaultPlan",
    "help_text",
    "parse_faults",
]

ATTACKER_KINDS: Final[dict[str, tuple[str, dict[str, str]]]] = {
    "spoof": (
        "forged GatewayCorrection of ANGLE deg on every SimSync: valid CRC, next counter, the "
        "right sync cycle and freshness byte, but no key (a wrong MAC)",
        {"angle": "3.0"},
    ),
    "replay": (
        "genuine GatewayCorrection frames recorded from FROM s on, sent again byte for byte, "
        "one per SimSync",
        {"from": "0"},
    ),
    "flood": (
        "N frames per SimSync on ID (hex; 'foreign' = random IDs no node uses, 0x000 = the "
        "highest priority)",
        {"id": "0x000", "n": "20"},
    ),
}
LIFECYCLE_KINDS: Final[dict[str, tuple[str, dict[str, str]]]] = {
    "gateway-kill": (
        "the gateway dies at START without last words (SIGKILL); with -END it restarts at END",
        {},
    ),
    "gateway-restart": (
        "a new gateway process starts at START, its SecOC freshness kept in a file",
        {},
    ),
    "gateway-stall": (
        "the gateway stops over [START, END) and then goes on, as a process stopped (SIGSTOP) "
        "and continued: it reads and sends nothing, then takes what queued; its deadline "
        "supervision sees the skipped cycles (more than 20 of 100: FAULT, then a restart "
        "through INIT once they have left the window). Needs END",
        {},
    ),
}
ALL_KINDS: Final = {**SENSOR_KINDS, **ATTACKER_KINDS, **LIFECYCLE_KINDS}


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one run, split by who injects them. ``windows`` keeps the user's order."""

    windows: tuple[FaultWindow, ...] = ()
    sensor: tuple[SensorFault, ...] = ()
    attacker: tuple[FaultWindow, ...] = ()
    kill_s: float | None = None
    restart_s: float | None = None
    stalls: tuple[FaultWindow, ...] = ()

    def __bool__(self) -> bool:
        return bool(self.windows)

    @property
    def sensor_specs(self) -> tuple[str, ...]:
        return tuple(f.window.text for f in self.sensor)

    @property
    def stalls_s(self) -> tuple[tuple[float, float], ...]:
        """The gateway-stall windows, ``(START, END)`` [s], for both nodes."""
        return tuple((w.start_s, w.end_s) for w in self.stalls)


def _check_attacker(window: FaultWindow) -> None:
    opts = window.options
    try:
        if window.kind == "spoof":
            angle = float(opts["angle"])
            if not math.isfinite(angle):
                raise ValueError
        elif window.kind == "replay":
            start = float(opts["from"])
            if not 0 <= start < window.start_s:
                raise FaultSpecError(
                    f"--inject {window.text!r}: expected from in [0, START), so something is "
                    f"recorded before it is replayed, but got {opts['from']!r}"
                )
        elif window.kind == "flood":
            n = int(opts["n"])
            if opts["id"].lower() != "foreign":
                fid = int(opts["id"], 16)
                if not 0 <= fid <= 0x7FF:
                    raise ValueError
            if not 1 <= n <= 1000:
                raise ValueError
    except FaultSpecError:
        raise
    except ValueError:
        raise FaultSpecError(
            f"--inject {window.text!r}: expected options "
            + ", ".join(f"{k}={v}" for k, v in ATTACKER_KINDS[window.kind][1].items())
            + " (angle in deg, id a hex 11-bit ID or 'foreign', n in 1..1000), but got "
            + ", ".join(f"{k}={v}" for k, v in opts.items())
        ) from None


def parse_faults(specs: Sequence[str]) -> FaultPlan:
    """Parse every ``--inject`` spec; :class:`FaultSpecError` (one line) on the first bad one."""
    kinds = {k: opts for k, (_, opts) in ALL_KINDS.items()}
    windows: list[FaultWindow] = []
    sensor: list[SensorFault] = []
    attacker: list[FaultWindow] = []
    kill_s: float | None = None
    restart_s: float | None = None
    stalls: list[FaultWindow] = []
    for spec in specs:
        window = parse_window(spec, kinds)
        windows.append(window)
        if window.kind in SENSOR_KINDS:
            sensor.append(sensor_fault(window))
        elif window.kind in ATTACKER_KINDS:
            _check_attacker(window)
            attacker.append(window)
        elif window.kind == "gateway-stall":
            if not math.isfinite(window.end_s):
                raise FaultSpecError(
                    f"--inject {spec!r}: expected an END (gateway-stall@START-END, say "
                    f"{window.start_s:g}-{window.start_s + 0.3:g}); a gateway that never goes "
                    f"on is gateway-kill"
                )
            stalls.append(window)
        else:
            if window.kind == "gateway-kill":
                if kill_s is not None:
                    raise FaultSpecError(f"--inject {spec!r}: the gateway can be killed once")
                kill_s = window.start_s
                if math.isfinite(window.end_s):
                    restart_s = window.end_s
            else:
                if restart_s is not None:
                    raise FaultSpecError(f"--inject {spec!r}: the gateway can be restarted once")
                restart_s = window.start_s
    if restart_s is not None and (kill_s is None or restart_s <= kill_s):
        raise FaultSpecError(
            "--inject gateway-restart: expected a gateway-kill before it "
            "(e.g. gateway-kill@9.5 gateway-restart@10.5, or gateway-kill@9.5-10.5)"
        )
    if restart_s is not None:  # the kill's window lasts until the restart
        windows = [replace(w, end_s=restart_s) if w.kind == "gateway-kill" else w for w in windows]
    _check_stalls(stalls, kill_s, restart_s)
    return FaultPlan(
        tuple(windows), tuple(sensor), tuple(attacker), kill_s, restart_s, tuple(stalls)
    )


def _check_stalls(
    stalls: Sequence[FaultWindow], kill_s: float | None, restart_s: float | None
) -> None:
    """No two stalls overlap, and none overlaps the time the gateway is dead."""
    spans = sorted(stalls, key=lambda w: w.start_s)
    for a, b in itertools.pairwise(spans):
        if b.start_s < a.end_s:
            raise FaultSpecError(
                f"--inject {b.text!r}: expected gateway stalls that do not overlap, but it "
                f"overlaps {a.text!r}"
            )
    if kill_s is not None:
        dead_until = math.inf if restart_s is None else restart_s
        for w in spans:
            if w.start_s < dead_until and kill_s < w.end_s:
                raise FaultSpecError(
                    f"--inject {w.text!r}: expected a gateway stall while the gateway runs, "
                    f"but it overlaps its kill"
                )


def help_text(width: int = 88) -> str:
    """The fault kinds for ``rda run --help``."""
    lines = [
        "fault injection (--inject SPEC, repeatable; times are simulated seconds):",
        "  SPEC = KIND@START[-END][:KEY=VALUE,...]   window [START, END), open-ended without END",
        "  e.g.   camera-dropout@5.0-5.5   counter-jump@3-3.5:id=VehicleSpeed,by=5",
        "         spoof@2-3:angle=3   gateway-kill@9.5   gateway-restart@10.5",
        "         gateway-stall@6.0-6.3",
        "  ID   = SteeringAngle | CameraLane | VehicleSpeed | ActuatorStatus",
        "",
        "  KIND[:OPTIONS=DEFAULTS]",
    ]
    for kind, (text, opts) in ALL_KINDS.items():
        keys = ",".join(f"{k}={v or '(per ID)'}" for k, v in opts.items())
        lines.append(f"  {kind}" + (f":{keys}" if keys else ""))
        lines += textwrap.wrap(text, width, initial_indent=" " * 6, subsequent_indent=" " * 6)
    note = (
        "NaN on the wire: a DBC integer field cannot carry NaN; a sensor without a value sends "
        "its field's not-available raw pattern (signed: 0x8000, unsigned: 0xFFFF), which the "
        "nan fault sends flagged valid, with a good CRC and counter."
    )
    lines += ["", *textwrap.wrap(note, width, initial_indent="  ", subsequent_indent="  ")]
    lines += ["", *textwrap.wrap(
        "The summary reports per fault what the gateway did (GatewayStatus modes with their "
        "reason codes, fault bits, time to its first reaction), what the actuator did, the "
        "output bound, and whether the car stayed on the road during the fault and 0.5 s "
        "after it, all decoded from the log.",
        width, initial_indent="  ", subsequent_indent="  ",
    )]  # fmt: skip
    return "\n".join(lines)
