"""The one codec both CAN nodes use: frame dataclasses in SI units <-> ``can.Message``.

The wire contract is ``dbc/rda.dbc``. Signals there are in degrees, metres and m/s; the frame
dataclasses (:mod:`dbc.frames`, re-exported here) are in radians, metres and m/s. Degrees are
converted here and nowhere else.
Every frame carries an AUTOSAR E2E profile 2 alive counter and CRC (:mod:`dbc.e2e`); the
per-message Data IDs are the DBC's ``E2EDataIDList`` attributes.

Encoding saturates each physical value to its DBC range (a sensor clips, it does not throw) and
rejects non-finite values (those are programming errors). Decoding never raises on bus data: a
wrong length, a bad CRC or an undefined enum code are reported in :class:`Decoded`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources
from pathlib import Path
from typing import Any, Final, TypeAlias, TypeVar

import can
import cantools.database.can as cantools_can

from dbc import e2e
from dbc.can_frame import CanFrame
from dbc.frames import (
    ActuatorState,
    ActuatorStatus,
    CameraLane,
    Faults,
    Frame,
    GatewayCorrection,
    GatewayMode,
    GatewayStatus,
    ModeReason,
    SimSync,
    SimTruth,
    SteeringAngle,
    VehicleSpeed,
)
from rda_base.errors import DbcError

__all__ = [
    "FRAME_TYPES",
    "ActuatorState",
    "ActuatorStatus",
    "CameraLane",
    "Codec",
    "Decoded",
    "Faults",
    "Frame",
    "GatewayCorrection",
    "GatewayMode",
    "GatewayStatus",
    "ModeReason",
    "SimSync",
    "SimTruth",
    "SteeringAngle",
    "VehicleSpeed",
    "load_database",
]

DBC_RESOURCE: Final = "rda.dbc"
_DEG_PER_RAD: Final = 180.0 / math.pi
_RAD_PER_DEG: Final = math.pi / 180.0
_CYCLE_MODULO: Final = 1 << 32  # SimSync.cycle is sent modulo 2^32


# Plain ints, not Faults members: IntFlag arithmetic costs microseconds per operation.
_FAULT_SIGNALS: Final = tuple(
    (int(flag), name)
    for flag, name in (
        (Faults.CAMERA_TIMEOUT, "GWS_FltCameraTimeout"),
        (Faults.STEERING_TIMEOUT, "GWS_FltSteeringTimeout"),
        (Faults.SPEED_TIMEOUT, "GWS_FltSpeedTimeout"),
        (Faults.ACTUATOR_TIMEOUT, "GWS_FltActuatorTimeout"),
        (Faults.E2E_ERROR, "GWS_FltE2E"),
        (Faults.OVERRUN, "GWS_FltOverrun"),
        (Faults.IMPLAUSIBLE, "GWS_FltImplausible"),
        (Faults.SPEED_NOT_CERTIFIED, "GWS_FltSpeedNotCertified"),
    )
)


Signals: TypeAlias = dict[str, float]


@dataclass(frozen=True, slots=True, init=False)
class Decoded:
    """One received frame of a known identifier.

    ``frame`` is None when the payload cannot be interpreted: wrong length, or an enum code the
    DBC does not define. ``counter`` is None when the payload is too short to hold one. A
    frame with ``crc_ok`` False is still decoded, for diagnostics; do not use its data.
    """

    frame_type: type[Frame]
    frame: Frame | None
    counter: int | None
    crc_ok: bool
    length_ok: bool

    def __init__(  # written out, as the frames' (dbc.frames)
        self,
        frame_type: type[Frame],
        frame: Frame | None,
        counter: int | None,
        crc_ok: bool,
        length_ok: bool,
    ) -> None:
        object.__setattr__(self, "frame_type", frame_type)
        object.__setattr__(self, "frame", frame)
        object.__setattr__(self, "counter", counter)
        object.__setattr__(self, "crc_ok", crc_ok)
        object.__setattr__(self, "length_ok", length_ok)

    @property
    def ok(self) -> bool:
        """True if the frame may be used (length, CRC and values all good)."""
        return self.length_ok and self.crc_ok and self.frame is not None


# --- SI frame <-> DBC signal values (degrees only here) -------------------------------------


_E = TypeVar("_E", bound=IntEnum)


def _by_code(enum_type: type[_E]) -> dict[int, _E]:
    return {int(member): member for member in enum_type}


# An enum signal's member by its code, from these: an IntEnum's own lookup, EnumType(code), is
# a Python call of ~0.4 us
_ACTUATOR_STATES: Final = _by_code(ActuatorState)
_MODES: Final = _by_code(GatewayMode)
_REASONS: Final = _by_code(ModeReason)


def _member(members: Mapping[int, _E], code: float, enum_type: type[IntEnum]) -> _E:
    """The member of ``code``; ValueError for a code the DBC does not define."""
    member = members.get(int(code))
    if member is None:
        raise ValueError(f"{code} is not a valid {enum_type.__name__}")
    return member


def _steering_to(f: SteeringAngle) -> Signals:
    return {"SAS_AngleValid": f.valid, "SAS_FrontWheelAngle": f.delta_driver_rad * _DEG_PER_RAD}


def _steering_from(s: Mapping[str, float]) -> SteeringAngle:
    return SteeringAngle(s["SAS_FrontWheelAngle"] * _RAD_PER_DEG, s["SAS_AngleValid"] == 1)


def _camera_to(f: CameraLane) -> Signals:
    return {
        "CAM_LaneValid": f.valid,
        "CAM_Quality": f.quality,
        "CAM_LaneOffsetLA": f.y_la_m,
        "CAM_LookAheadDist": f.look_ahead_m,
        "CAM_MeasurementAge": f.age_s,
    }


def _camera_from(s: Mapping[str, float]) -> CameraLane:
    return CameraLane(
        s["CAM_LaneOffsetLA"],
        s["CAM_LookAheadDist"],
        int(s["CAM_Quality"]),
        s["CAM_LaneValid"] == 1,
        s["CAM_MeasurementAge"],
    )


def _speed_to(f: VehicleSpeed) -> Signals:
    return {"VCU_SpeedValid": f.valid, "VCU_Speed": f.speed_mps}


def _speed_from(s: Mapping[str, float]) -> VehicleSpeed:
    return VehicleSpeed(s["VCU_Speed"], s["VCU_SpeedValid"] == 1)


def _actuator_to(f: ActuatorStatus) -> Signals:
    return {
        "EPS_State": f.state,
        "EPS_Saturated": f.saturated,
        "EPS_RateLimited": f.rate_limited,
        "EPS_AppliedAngle": f.delta_applied_rad * _DEG_PER_RAD,
    }


def _actuator_from(s: Mapping[str, float]) -> ActuatorStatus:
    return ActuatorStatus(
        s["EPS_AppliedAngle"] * _RAD_PER_DEG,
        _member(_ACTUATOR_STATES, s["EPS_State"], ActuatorState),
        s["EPS_Saturated"] == 1,
        s["EPS_RateLimited"] == 1,
    )


def _correction_to(f: GatewayCorrection) -> Signals:
    return {
        "GWC_Active": f.active,
        "GWC_CorrectionAngle": f.delta_correction_rad * _DEG_PER_RAD,
        "GWC_SyncCycle": f.sync_cycle % 256,
    }


def _correction_from(s: Mapping[str, float]) -> GatewayCorrection:
    return GatewayCorrection(
        s["GWC_CorrectionAngle"] * _RAD_PER_DEG, s["GWC_Active"] == 1, int(s["GWC_SyncCycle"])
    )


def _status_to(f: GatewayStatus) -> Signals:
    faults = int(f.faults)
    signals: Signals = {name: faults & bit != 0 for bit, name in _FAULT_SIGNALS}
    signals["GWS_Mode"] = f.mode
    signals["GWS_OverrunCount"] = f.overrun_count  # saturates at 65535 (DBC range)
    signals["GWS_LaneOffsetDesEst"] = f.y_la_desired_est_m
    signals["GWS_ModeReason"] = f.reason
    return signals


def _status_from(s: Mapping[str, float]) -> GatewayStatus:
    faults = sum(bit for bit, name in _FAULT_SIGNALS if s[name])
    return GatewayStatus(
        _member(_MODES, s["GWS_Mode"], GatewayMode),
        Faults(faults),
        int(s["GWS_OverrunCount"]),
        s["GWS_LaneOffsetDesEst"],
        _member(_REASONS, s["GWS_ModeReason"], ModeReason),
    )


def _sync_to(f: SimSync) -> Signals:
    return {"SYNC_Cycle": f.cycle % _CYCLE_MODULO}


def _sync_from(s: Mapping[str, float]) -> SimSync:
    return SimSync(int(s["SYNC_Cycle"]))


def _truth_to(f: SimTruth) -> Signals:
    return {"TRU_LateralOffsetCG": f.y_cg_m, "TRU_LaneOffsetLADesired": f.y_la_desired_true_m}


def _truth_from(s: Mapping[str, float]) -> SimTruth:
    return SimTruth(s["TRU_LateralOffsetCG"], s["TRU_LaneOffsetLADesired"])


@dataclass(frozen=True, slots=True)
class _Binding:
    message: str  # DBC message name
    prefix: str  # signal prefix: <prefix>_CRC, <prefix>_Counter
    to_signals: Callable[[Any], Signals]
    from_signals: Callable[[Mapping[str, float]], Frame]
    probe: Frame  # any instance, used to check the binding against the DBC
    enums: tuple[tuple[str, type[IntEnum]], ...] = ()


_BINDINGS: Final[Mapping[type[Frame], _Binding]] = {
    SteeringAngle: _Binding(
        "SteeringAngle", "SAS", _steering_to, _steering_from, SteeringAngle(0.0)
    ),
    CameraLane: _Binding("CameraLane", "CAM", _camera_to, _camera_from, CameraLane(0.0, 0.0)),
    VehicleSpeed: _Binding("VehicleSpeed", "VCU", _speed_to, _speed_from, VehicleSpeed(0.0)),
    ActuatorStatus: _Binding(
        "ActuatorStatus",
        "EPS",
        _actuator_to,
        _actuator_from,
        ActuatorStatus(0.0, ActuatorState.IDLE),
        (("EPS_State", ActuatorState),),
    ),
    GatewayCorrection: _Binding(
        "GatewayCorrection",
        "GWC",
        _correction_to,
        _correction_from,
        GatewayCorrection(0.0, False),
    ),
    GatewayStatus: _Binding(
        "GatewayStatus",
        "GWS",
        _status_to,
        _status_from,
        GatewayStatus(GatewayMode.OFF, Faults.NONE, 0, 0.0),
        (("GWS_Mode", GatewayMode), ("GWS_ModeReason", ModeReason)),
    ),
    SimSync: _Binding("SimSync", "SYNC", _sync_to, _sync_from, SimSync(0)),
    SimTruth: _Binding("SimTruth", "TRU", _truth_to, _truth_from, SimTruth(0.0, 0.0)),
}

FRAME_TYPES: Final[tuple[type[Frame], ...]] = tuple(_BINDINGS)


# --- database ---------------------------------------------------------------------------------


def load_database(path: str | Path | None = None) -> cantools_can.Database:
    """Load the wire contract: the packaged ``dbc/rda.dbc`` unless ``path`` is given.

    Raises
    ------
    DbcError
        If the file cannot be read or parsed; the one-line message names the file.
    """
    try:
        if path is None:
            name = f"dbc/{DBC_RESOURCE}"
            text = resources.files("dbc").joinpath(DBC_RESOURCE).read_text(encoding="utf-8")
        else:
            name = str(path)
            text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise DbcError(f"cannot read DBC file {name}: {_one_line(err)}") from err
    database = cantools_can.Database(strict=True)
    try:
        database.add_dbc_string(text)
    # The parser raises textparser, cantools and plain Python errors alike; all mean "bad file".
    except Exception as err:
        raise DbcError(f"cannot load DBC file {name}: {_one_line(err)}") from err
    return database


def _one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


# --- codec ------------------------------------------------------------------------------------


class _Spec:
    """Everything encode/decode need for one message, looked up once."""

    __slots__ = (
        "counter_signal",
        "crc_signal",
        "cycle_time_s",
        "data_ids",
        "decode_signals",
        "delay_time_s",
        "e2e_length",
        "encode_signals",
        "frame_id",
        "frame_type",
        "from_signals",
        "length",
        "limits",
        "secoc_signals",
        "to_signals",
    )

    def __init__(
        self, frame_type: type[Frame], binding: _Binding, message: cantools_can.Message
    ) -> None:
        where = f"message {binding.message} in the DBC"
        self.frame_type = frame_type
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.crc_signal = f"{binding.prefix}_CRC"
        self.counter_signal = f"{binding.prefix}_Counter"
        self.to_signals = binding.to_signals
        self.from_signals = binding.from_signals
        self.encode_signals: Callable[..., bytes] = message.encode
        self.decode_signals: Callable[..., Mapping[str, Any]] = message.decode_simple
        if message.is_extended_frame or message.is_fd or message.length != 8:
            raise DbcError(f"expected {where} to be a classic 8-byte frame with an 11-bit ID")
        if not message.cycle_time:
            raise DbcError(f"expected a GenMsgCycleTime for {where}")
        self.cycle_time_s: float = message.cycle_time / 1000.0
        attributes = message.dbc.attributes if message.dbc is not None else {}
        delay = attributes.get("GenMsgDelayTime")
        #: GenMsgDelayTime: the fewest seconds between two frames sent on a change (0: none)
        self.delay_time_s: float = float(delay.value) / 1000.0 if delay is not None else 0.0
        if "E2EDataIDList" not in attributes:
            raise DbcError(f"expected an E2EDataIDList attribute for {where}")
        try:
            self.data_ids = e2e.parse_data_id_list(str(attributes["E2EDataIDList"].value))
        except ValueError as err:
            raise DbcError(f"bad E2EDataIDList for {where}: {err}") from err
        signals = {signal.name: signal for signal in message.signals}
        _check_layout(signals, self.crc_signal, 0, 8, where)
        _check_layout(signals, self.counter_signal, 8, 4, where)
        expected = {*binding.to_signals(binding.probe), self.crc_signal, self.counter_signal}
        # A SecOC-secured message (<prefix>_Freshness, <prefix>_MAC): E2E covers the authentic
        # PDU before the freshness byte; the node's SecOC sender fills freshness and MAC.
        self.secoc_signals = tuple(
            name for name in (f"{binding.prefix}_Freshness", f"{binding.prefix}_MAC")
            if name in signals
        )  # fmt: skip
        self.e2e_length: int | None = None
        if self.secoc_signals:
            if len(self.secoc_signals) != 2:
                raise DbcError(f"expected both {binding.prefix}_Freshness and _MAC in {where}")
            self.e2e_length = signals[f"{binding.prefix}_Freshness"].start // 8
            expected.update(self.secoc_signals)
        if expected != set(signals):
            raise DbcError(
                f"expected signals {sorted(expected)} in {where}, but got {sorted(signals)}"
            )
        for name, enum_type in binding.enums:
            choices = {int(k): str(v) for k, v in (signals[name].choices or {}).items()}
            if choices != {member.value: member.name for member in enum_type}:
                raise DbcError(f"expected VAL_ of {name} to match {enum_type.__name__}")
        unlimited = {self.crc_signal, self.counter_signal}.union(self.secoc_signals)
        self.limits = tuple(
            (name, float(s.minimum), float(s.maximum))
            for name, s in signals.items()
            if name not in unlimited
            and s.minimum is not None
            and s.maximum is not None
        )


def _check_layout(
    signals: Mapping[str, Any], name: str, start: int, length: int, where: str
) -> None:
    signal = signals.get(name)
    if (
        signal is None
        or signal.start != start
        or signal.length != length
        or signal.byte_order != "little_endian"
        or signal.is_signed
    ):
        raise DbcError(f"expected {name} at {start}|{length}@1+ in {where} (E2E profile 2)")


def _type_names() -> str:
    return ", ".join(t.__name__ for t in FRAME_TYPES)


class Codec:
    """Encode frame dataclasses to ``can.Message`` and back, with E2E protection.

    Parameters
    ----------
    database
        The wire contract, usually ``load_database()``.

    Raises
    ------
    DbcError
        If the database does not match the frames this codec knows.
    """

    def __init__(self, database: cantools_can.Database) -> None:
        self.database = database
        self._by_type: dict[type[Frame], _Spec] = {}
        for frame_type, binding in _BINDINGS.items():
            try:
                message = database.get_message_by_name(binding.message)
            except KeyError:
                raise DbcError(f"expected message {binding.message} in the DBC") from None
            self._by_type[frame_type] = _Spec(frame_type, binding, message)
        self._by_id = {spec.frame_id: spec for spec in self._by_type.values()}
        baudrate = database.dbc.attributes.get("Baudrate") if database.dbc else None
        self.bitrate_bps: int | None = int(baudrate.value) if baudrate is not None else None

    @classmethod
    def default(cls) -> Codec:
        """The codec of the packaged DBC."""
        return cls(load_database())

    def frame_id(self, frame_type: type[Frame]) -> int:
        """11-bit arbitration ID of a frame type."""
        return self._by_type[frame_type].frame_id

    def cycle_time_s(self, frame_type: type[Frame]) -> float:
        """Send period of a frame type, from the DBC's GenMsgCycleTime."""
        return self._by_type[frame_type].cycle_time_s

    def delay_time_s(self, frame_type: type[Frame]) -> float:
        """Least time between two spontaneous frames of a type, from the DBC's
        GenMsgDelayTime (0.0 when the message has none)."""
        return self._by_type[frame_type].delay_time_s

    def scale(self, frame_type: type[Frame], signal: str) -> float:
        """The resolution (DBC factor) of one of a frame type's signals."""
        message = self.database.get_message_by_frame_id(self.frame_id(frame_type))
        return float(message.get_signal_by_name(signal).scale)

    def secured(self, frame_type: type[Frame]) -> bool:
        """Whether frames of this type carry a SecOC freshness value and MAC."""
        return bool(self._by_type[frame_type].secoc_signals)

    def data_ids(self, frame_type: type[Frame]) -> tuple[int, ...]:
        """E2E profile 2 DataIDList of a frame type, indexed by the counter."""
        return self._by_type[frame_type].data_ids

    def frame_type(self, frame_id: int) -> type[Frame] | None:
        """Frame type of an arbitration ID, or None if the DBC does not define it."""
        spec = self._by_id.get(frame_id)
        return spec.frame_type if spec is not None else None

    def encode(self, frame: Frame, counter: int) -> can.Message:
        """Encode one frame with its alive counter (0..15) and CRC.

        Raises
        ------
        TypeError
            If ``frame`` is not one of the frame dataclasses.
        ValueError
            If ``counter`` is outside 0..15 or a physical value is not finite.
        """
        spec = self._by_type.get(type(frame))
        if spec is None:
            raise TypeError(f"expected one of {_type_names()}, but got {type(frame).__name__}")
        if not 0 <= counter < e2e.COUNTER_MODULO:
            raise ValueError(f"expected a counter in [0, 15], but got {counter}")
        signals = spec.to_signals(frame)
        for name, lo, hi in spec.limits:
            value = signals[name]
            if not lo <= value <= hi:
                if not math.isfinite(value):
                    raise ValueError(f"expected a finite value for {name}, but got {value}")
                signals[name] = lo if value < lo else hi
        signals[spec.crc_signal] = 0
        signals[spec.counter_signal] = counter
        for name in spec.secoc_signals:
            signals[name] = 0
        payload = bytearray(spec.encode_signals(signals, scaling=True, strict=False))
        e2e.protect(payload, spec.data_ids, spec.e2e_length)
        return CanFrame(  # a can.Message, cheaper to copy on python-can's virtual bus
            arbitration_id=spec.frame_id, data=payload, is_extended_id=False, dlc=spec.length
        )

    def decode(self, msg: can.Message) -> Decoded | None:
        """Decode one received message; never raises on bus data.

        Returns None for identifiers the DBC does not define (and for extended-ID and error
        frames); otherwise a :class:`Decoded` with the faults flagged.
        """
        if msg.is_extended_id or msg.is_error_frame:
            return None
        spec = self._by_id.get(msg.arbitration_id)
        if spec is None:
            return None
        data = msg.data
        if msg.is_remote_frame or len(data) != spec.length or msg.dlc != spec.length:
            counter = e2e.counter_of(data) if len(data) >= 2 else None
            return Decoded(spec.frame_type, None, counter, False, False)
        payload = bytes(data)
        crc_ok = e2e.crc_ok(payload, spec.data_ids, spec.e2e_length)
        try:
            frame: Frame | None = spec.from_signals(
                spec.decode_signals(payload, decode_choices=False)
            )
        except ValueError:  # an enum code the DBC does not define
            frame = None
        return Decoded(spec.frame_type, frame, e2e.counter_of(payload), crc_ok, True)
