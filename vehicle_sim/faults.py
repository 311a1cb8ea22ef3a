"""Sensor-side fault injection: the car's own frames, broken on purpose in a window of time.

The fault specification syntax (``rda run --inject SPEC``) is defined here, once, because the
car's faults are parsed here and :mod:`rda.faults` reuses the same grammar for the faults of
the other participants::

    KIND@START[-END][:KEY=VALUE[,KEY=VALUE...]]

``START`` and ``END`` are simulated time in seconds (lock step: ``SimSync cycle x 10 ms``). The
window is ``[START, END)``; without ``END`` it lasts to the end of the run. Examples:
``camera-dropout@5.0-5.5``, ``counter-jump@3-3.5:id=VehicleSpeed,by=5``,
``nan@2-2.2:id=CameraLane``.

The car's faults (:data:`SENSOR_KINDS`) are applied by :class:`SensorFaults` through one hook
of :meth:`vehicle_sim.node.VehicleNode.frames_for`: first on the frame values (what the sensor
measures, before encoding), then on the encoded messages (what goes on the wire). A dropped
frame is not sent at all: the node never counts it as sent, so "nothing is lost" still holds.

NaN on the wire. A DBC integer field cannot carry a NaN, so a sensor that has no value sends its
field's *not available* raw pattern: the most negative raw value of a signed field (``0x8000``
of a 16-bit one, -32.768 deg or m) and all ones of an unsigned one (``0xFFFF``: 655.35 m/s). The
``nan`` fault sends exactly that pattern with the validity bit still set and a correct CRC and
counter: a sensor that claims a value it does not have. Catching it is the receiver's job
(plausibility), not E2E's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Final

import can

from dbc import e2e
from dbc.codec import (
    ActuatorStatus,
    CameraLane,
    Codec,
    Frame,
    SteeringAngle,
    VehicleSpeed,
)
from rda_base.errors import FaultSpecError
from rda_base.units import RAD_PER_DEG

__all__ = [
    "SENSOR_FRAMES",
    "SENSOR_KINDS",
    "FaultWindow",
    "SensorFault",
    "SensorFaults",
    "parse_sensor_fault",
    "parse_window",
]

#: the car's frames a fault may name with ``id=`` (by message name, case-insensitive)
SENSOR_FRAMES: Final[dict[str, type[Frame]]] = {
    t.__name__.lower(): t for t in (SteeringAngle, CameraLane, VehicleSpeed, ActuatorStatus)
}

#: kind -> (one-line description, allowed options with their defaults)
SENSOR_KINDS: Final[dict[str, tuple[str, dict[str, str]]]] = {
    "camera-dropout": ("the camera sends no CameraLane frame", {}),
    "camera-frozen": ("the camera repeats the lane offset it had at START", {}),
    "camera-quality": ("CameraLane carries quality Q (0 none .. 3 high)", {"q": "0"}),
    "crc-burst": ("every frame of ID has a corrupted CRC", {"id": "SteeringAngle"}),
    "counter-jump": (
        "the alive counter of ID jumps by BY at START (and back at END)",
        {"id": "VehicleSpeed", "by": "5"},
    ),
    "out-of-range": (
        "ID carries VALUE (DBC units: deg, m, m/s; default: an implausible one), flagged valid",
        {"id": "CameraLane", "value": ""},
    ),
    "nan": (
        "ID carries its field's not-available raw pattern, flagged valid",
        {"id": "CameraLane"},
    ),
    "steering-loss": (
        "no SteeringAngle frame (how=invalid: sent, flagged invalid)",
        {"how": "drop"},
    ),
    "speed-loss": ("no VehicleSpeed frame (how=invalid: sent, flagged invalid)", {"how": "drop"}),
}

#: the implausible value ``out-of-range`` sends by default, in the DBC's units
_DEFAULT_OUT_OF_RANGE: Final[dict[type[Frame], float]] = {
    CameraLane: 30.0,  # m: 30 m off the lane at the look-ahead, inside the field's +-32.767
    SteeringAngle: 30.0,  # deg of front-wheel angle
    VehicleSpeed: 99.0,  # m/s
    ActuatorStatus: 30.0,  # deg applied, beyond the actuator's 5 deg authority
}
#: the value signal of each sensor frame (what ``nan`` overwrites)
_VALUE_SIGNAL: Final[dict[type[Frame], str]] = {
    CameraLane: "CAM_LaneOffsetLA",
    SteeringAngle: "SAS_FrontWheelAngle",
    VehicleSpeed: "VCU_Speed",
    ActuatorStatus: "EPS_AppliedAngle",
}


@dataclass(frozen=True)
class FaultWindow:
    """One parsed ``KIND@START[-END][:OPTIONS]``; ``end_s`` is inf for an open window."""

    kind: str
    start_s: float
    end_s: float
    options: Mapping[str, str] = field(default_factory=dict)
    text: str = ""

    def active(self, t_s: float) -> bool:
        # a hair of tolerance: t_s = k * 0.01 is not exact in binary
        return self.start_s - 1e-9 <= t_s < self.end_s - 1e-9


def _number(text: str, what: str, spec: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise FaultSpecError(
            f"--inject {spec!r}: expected {what} as seconds >= 0, but got {text!r}"
        )
    return value


def parse_window(spec: str, kinds: Mapping[str, dict[str, str]]) -> FaultWindow:
    """Parse ``spec`` for one of ``kinds`` (kind -> allowed options with defaults).

    Raises
    ------
    FaultSpecError
        Bad syntax, an unknown kind or option, or an empty window.
    """
    text = spec.strip()
    head, _, opts = text.partition(":")
    kind, at, when = head.partition("@")
    kind = kind.strip().lower()
    if kind not in kinds:
        raise FaultSpecError(
            f"--inject {spec!r}: expected a fault kind in [{', '.join(kinds)}], but got {kind!r}"
        )
    if not at or not when.strip():
        raise FaultSpecError(
            f"--inject {spec!r}: expected KIND@START[-END][:KEY=VALUE,...], e.g. {kind}@5.0-5.5"
        )
    if when.strip().startswith("-"):  # "-1" would split as START '' and END 1
        raise FaultSpecError(
            f"--inject {spec!r}: expected START as seconds >= 0, but got a negative time"
        )
    start_text, dash, end_text = when.strip().partition("-")
    start = _number(start_text, "START", spec)
    end = _number(end_text, "END", spec) if dash else math.inf
    if not end > start:
        raise FaultSpecError(f"--inject {spec!r}: expected END > START, but got {start:g}-{end:g}")
    allowed = kinds[kind]
    options = dict(allowed)
    for item in filter(None, (s.strip() for s in opts.split(","))):
        key, eq, value = item.partition("=")
        key = key.strip().lower()
        if not eq or key not in allowed:
            keys = ", ".join(allowed) or "none"
            raise FaultSpecError(
                f"--inject {spec!r}: expected options KEY=VALUE with KEY in [{keys}], "
                f"but got {item!r}"
            )
        options[key] = value.strip()
    return FaultWindow(kind, start, end, options, text)


def _frame_type(window: FaultWindow) -> type[Frame]:
    name = window.options["id"].lower()
    frame_type = SENSOR_FRAMES.get(name)
    if frame_type is None:
        names = ", ".join(t.__name__ for t in SENSOR_FRAMES.values())
        raise FaultSpecError(
            f"--inject {window.text!r}: expected id in [{names}], but got {window.options['id']!r}"
        )
    return frame_type


@dataclass(frozen=True)
class SensorFault:
    """One car-side fault: its window, and what it breaks."""

    window: FaultWindow
    frame_type: type[Frame] | None = None  #: the frame it acts on (None: several/implicit)
    value: float = math.nan  #: out-of-range: the value in DBC units; camera-quality: Q
    by: int = 0  #: counter-jump: the jump

    @property
    def kind(self) -> str:
        return self.window.kind


def parse_sensor_fault(spec: str) -> SensorFault:
    """One car-side ``--inject`` spec (see the module docstring); FaultSpecError if bad."""
    window = parse_window(spec, {k: opts for k, (_, opts) in SENSOR_KINDS.items()})
    return sensor_fault(window)


def sensor_fault(window: FaultWindow) -> SensorFault:
    """The :class:`SensorFault` of a parsed window of one of :data:`SENSOR_KINDS`."""
    kind, opts = window.kind, window.options
    if kind in ("camera-dropout", "camera-frozen"):
        return SensorFault(window, CameraLane)
    if kind == "camera-quality":
        q = opts["q"]
        if q not in ("0", "1", "2", "3"):
            raise FaultSpecError(f"--inject {window.text!r}: expected q in 0..3, but got {q!r}")
        return SensorFault(window, CameraLane, value=float(q))
    if kind in ("steering-loss", "speed-loss"):
        if opts["how"] not in ("drop", "invalid"):
            raise FaultSpecError(
                f"--inject {window.text!r}: expected how in [drop, invalid], "
                f"but got {opts['how']!r}"
            )
        return SensorFault(window, SteeringAngle if kind == "steering-loss" else VehicleSpeed)
    frame_type = _frame_type(window)
    if kind == "counter-jump":
        try:
            by = int(opts["by"])
        except ValueError:
            by = 0
        if not 1 <= by <= 15:
            raise FaultSpecError(
                f"--inject {window.text!r}: expected by in 1..15, but got {opts['by']!r}"
            )
        return SensorFault(window, frame_type, by=by)
    if kind == "out-of-range":
        text = opts["value"]
        if not text:
            return SensorFault(window, frame_type, value=_DEFAULT_OUT_OF_RANGE[frame_type])
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not math.isfinite(value):
            raise FaultSpecError(
                f"--inject {window.text!r}: expected a finite value, but got {text!r} "
                f"(for a sensor with no value use the nan fault)"
            )
        return SensorFault(window, frame_type, value=value)
    return SensorFault(window, frame_type)  # crc-burst, nan


def _out_of_range(frame: Frame, value: float) -> Frame:
    if isinstance(frame, CameraLane):
        return replace(frame, y_la_m=value, valid=True)
    if isinstance(frame, SteeringAngle):
        return replace(frame, delta_driver_rad=value * RAD_PER_DEG, valid=True)
    if isinstance(frame, VehicleSpeed):
        return replace(frame, speed_mps=value, valid=True)
    if isinstance(frame, ActuatorStatus):
        return replace(frame, delta_applied_rad=value * RAD_PER_DEG)
    return frame


class SensorFaults:
    """The car's active faults, applied to each period's frames (pure: no bus, no clock).

    Parameters
    ----------
    faults
        The faults, each with its window.
    codec
        The wire contract: IDs, Data IDs and signal layouts for the wire-level faults.
    """

    def __init__(self, faults: Sequence[SensorFault], codec: Codec) -> None:
        self.faults = tuple(faults)
        self.codec = codec
        self._frozen_y: dict[int, float] = {}  # camera-frozen: the value at its start
        self.applied: dict[str, int] = {f.window.text: 0 for f in self.faults}

    def __bool__(self) -> bool:
        return bool(self.faults)

    def on_frames(self, frames: list[Frame], t_s: float) -> list[Frame]:
        """The sensor level: values and presence of this period's frames at ``t_s``."""
        out = frames
        for i, fault in enumerate(self.faults):
            if not fault.window.active(t_s):
                continue
            kind = fault.kind
            kept: list[Frame] = []
            for frame in out:
                if type(frame) is not fault.frame_type:
                    kept.append(frame)
                    continue
                if kind in ("camera-dropout", "steering-loss", "speed-loss"):
                    if fault.window.options.get("how") == "invalid":
                        kept.append(replace(frame, valid=False))  # type: ignore[arg-type]
                    self.applied[fault.window.text] += 1
                    continue
                if kind == "camera-frozen" and isinstance(frame, CameraLane):
                    y = self._frozen_y.setdefault(i, frame.y_la_m)
                    frame = replace(frame, y_la_m=y)
                elif kind == "camera-quality" and isinstance(frame, CameraLane):
                    frame = replace(frame, quality=int(fault.value))
                elif kind == "out-of-range":
                    frame = _out_of_range(frame, fault.value)
                else:
                    kept.append(frame)
                    continue  # a wire-level fault: see on_messages
                self.applied[fault.window.text] += 1
                kept.append(frame)
            out = kept
        return out

    def on_messages(self, messages: list[can.Message], t_s: float) -> list[can.Message]:
        """The wire level: CRC, counter and raw patterns of the encoded frames at ``t_s``."""
        for fault in self.faults:
            if fault.kind not in ("crc-burst", "counter-jump", "nan") or not fault.window.active(
                t_s
            ):
                continue
            assert fault.frame_type is not None
            fid = self.codec.frame_id(fault.frame_type)
            for msg in messages:
                if msg.arbitration_id != fid:
                    continue
                self.applied[fault.window.text] += 1
                data = msg.data
                if fault.kind == "crc-burst":
                    data[0] ^= 0xFF  # any change breaks CRC-8H2F
                    continue
                if fault.kind == "counter-jump":
                    data[1] = (data[1] & 0xF0) | ((data[1] + fault.by) & 0x0F)
                else:
                    self._not_available(data, fault.frame_type)
                e2e.protect(data, self.codec.data_ids(fault.frame_type))
        return messages

    def _not_available(self, data: bytearray, frame_type: type[Frame]) -> None:
        message = self.codec.database.get_message_by_frame_id(self.codec.frame_id(frame_type))
        signal = message.get_signal_by_name(_VALUE_SIGNAL[frame_type])
        assert signal.byte_order == "little_endian"
        raw = 1 << (signal.length - 1) if signal.is_signed else (1 << signal.length) - 1
        mask = ((1 << signal.length) - 1) << signal.start
        word = int.from_bytes(data, "little")
        word = (word & ~mask) | (raw << signal.start)
        data[:] = word.to_bytes(len(data), "little")
