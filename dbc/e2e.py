"""AUTOSAR E2E profile 2 on our 8-byte frames: CRC, alive counter and the receiver's check.

Layout (profile 2): byte 0 is the CRC8 (polynomial 0x2F, ``CRC-8/AUTOSAR``) over bytes 1..7
followed by one Data ID byte; the low nibble of byte 1 is the alive counter 0..15. The Data ID is
taken from the message's DataIDList (16 entries) at index ``counter``, so a payload copied to
another message's identifier fails its CRC.

The CRC itself comes from the autosar-e2e package's C implementation (``e2e.crc``); a test
checks it against cantools' pure-Python profile 2 CRC (:mod:`cantools.autosar.end_to_end`).
This module only chooses the Data ID and keeps the receiver state. Everything here is pure
logic: no I/O, no clock. Timeouts are the receiver node's business.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from typing import Final, Protocol

from e2e.crc import calculate_crc8_h2f

COUNTER_MODULO: Final = 16  # profile 2 alive counter: 4 bits, 0..15, wraps
DATA_ID_LIST_LENGTH: Final = 16  # one Data ID per counter value
CRC_BYTE: Final = 0
COUNTER_BYTE: Final = 1
COUNTER_MASK: Final = 0x0F


def parse_data_id_list(text: str) -> tuple[int, ...]:
    """Parse a DataIDList written as 16 hexadecimal bytes separated by spaces.

    >>> parse_data_id_list(" ".join(f"{i:02X}" for i in range(16)))[-1]
    15

    Raises
    ------
    ValueError
        If there are not exactly 16 bytes in 0x00..0xFF.
    """
    fields = text.split()
    try:
        data_ids = tuple(int(field, 16) for field in fields)
    except ValueError:
        data_ids = ()
    if len(data_ids) != DATA_ID_LIST_LENGTH or not all(0 <= i <= 0xFF for i in data_ids):
        raise ValueError(
            f"expected {DATA_ID_LIST_LENGTH} hex bytes separated by spaces, but got {text!r}"
        )
    return data_ids


#: each Data ID as the one byte the CRC ends with, made once
_ONE_BYTE: Final = tuple(bytes((i,)) for i in range(256))


def crc(payload: bytes | bytearray, data_id: int, length: int | None = None) -> int:
    """Profile 2 CRC of a payload (byte 0, the CRC itself, is excluded), or of its first
    ``length`` bytes.

    CRC-8H2F over bytes 1.. and then the Data ID, as AUTOSAR's E2E Profile 2 defines it,
    computed by the autosar-e2e package's C implementation (about 0.2 us a frame, against
    about 5 us for cantools' pure-Python ``compute_profile2_crc``; the tests check the two
    agree).
    """
    if len(payload) < 2:
        raise ValueError(f"expected a payload of at least 2 bytes, but got {len(payload)}")
    # One C call over bytes 1.. and the Data ID's byte, made once: half the cost of chaining
    # two calls, and of building the byte each time (tests check the CRC against cantools)
    return calculate_crc8_h2f(bytes(payload[1:length]) + _ONE_BYTE[data_id])


def protect(payload: bytearray, data_ids: Sequence[int], length: int | None = None) -> None:
    """Write the CRC into byte 0, using the counter already in byte 1 to pick the Data ID.

    ``length``: the CRC covers bytes 1..length-1 only (a SecOC-secured frame, whose E2E-protected
    authentic PDU is its first ``length`` bytes); the whole payload if None.
    """
    payload[CRC_BYTE] = crc(payload, data_ids[payload[COUNTER_BYTE] & COUNTER_MASK], length)


def counter_of(payload: bytes | bytearray) -> int:
    """The alive counter of a payload of at least 2 bytes."""
    return payload[COUNTER_BYTE] & COUNTER_MASK


def crc_ok(payload: bytes | bytearray, data_ids: Sequence[int], length: int | None = None) -> bool:
    """True if byte 0 holds the CRC for this payload (its first ``length`` bytes, if given)
    and its counter's Data ID."""
    return crc(payload, data_ids[counter_of(payload)], length) == payload[CRC_BYTE]


class Counter:
    """Sender-side alive counter: 0, 1, ..., 15, 0, ...

    >>> c = Counter(14)
    >>> [c.next() for _ in range(3)]
    [14, 15, 0]
    """

    __slots__ = ("_value",)

    def __init__(self, start: int = 0) -> None:
        if not 0 <= start < COUNTER_MODULO:
            raise ValueError(
                f"expected a counter start in [0, {COUNTER_MODULO - 1}], but got {start}"
            )
        self._value = start

    @property
    def value(self) -> int:
        """The counter the next frame will carry."""
        return self._value

    def next(self) -> int:
        """Return the counter for this frame and advance."""
        value = self._value
        self._value = (value + 1) % COUNTER_MODULO
        return value


class E2EStatus(enum.Enum):
    """Result of checking one reception (a subset of AUTOSAR's E2E_P02CheckStatusType)."""

    OK = "ok"
    REPEATED = "repeated"  # same counter as the last accepted frame: stale data
    WRONG_SEQUENCE = "wrong_sequence"  # counter jumped by more than max_delta
    CRC_ERROR = "crc_error"
    LENGTH_ERROR = "length_error"
    NO_NEW_DATA = "no_new_data"  # nothing was received this cycle

    # Members are singletons compared by identity: hash them so, in C. Enum's own __hash__
    # (of the name) is a Python call, and a status is a dict key several times per frame.
    __hash__ = object.__hash__

    @property
    def ok(self) -> bool:
        """True if the data of this reception may be used."""
        return self is E2EStatus.OK


class E2EFrame(Protocol):
    """What the receiver needs from a decoded frame; :class:`dbc.codec.Decoded` fits."""

    @property
    def counter(self) -> int | None: ...

    @property
    def crc_ok(self) -> bool: ...

    @property
    def length_ok(self) -> bool: ...


class E2EReceiver:
    """Receiver state for one message: the last accepted counter.

    Parameters
    ----------
    max_delta
        Largest counter step still accepted as OK (AUTOSAR's MaxDeltaCounter). 1 accepts only
        consecutive frames; 2 tolerates one lost frame, and so on.

    The first frame after construction or :meth:`reset` is accepted and sets the reference.
    After a WRONG_SEQUENCE the receiver resynchronises on that frame, so the next consecutive
    frame is OK again. REPEATED, CRC_ERROR, LENGTH_ERROR and NO_NEW_DATA leave the state alone.

    >>> from types import SimpleNamespace as Rx
    >>> rx = E2EReceiver()
    >>> frames = [Rx(counter=c, crc_ok=True, length_ok=True) for c in (15, 0, 0, 3)]
    >>> [rx.check(f).name for f in frames]
    ['OK', 'OK', 'REPEATED', 'WRONG_SEQUENCE']
    >>> rx.check(None).name
    'NO_NEW_DATA'
    """

    __slots__ = ("_last", "max_delta")

    def __init__(self, max_delta: int = 1) -> None:
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(
                f"expected max_delta in [1, {COUNTER_MODULO - 1}], but got {max_delta}"
            )
        self.max_delta = max_delta
        self._last: int | None = None

    @property
    def last_counter(self) -> int | None:
        """Counter of the last accepted frame, or None before the first one."""
        return self._last

    def reset(self) -> None:
        """Forget the reference counter; the next valid frame is accepted."""
        self._last = None

    def check(self, received: E2EFrame | None) -> E2EStatus:
        """Check one reception; pass None for a cycle in which nothing arrived."""
        if received is None:
            return E2EStatus.NO_NEW_DATA
        counter = received.counter
        if not received.length_ok or counter is None:
            return E2EStatus.LENGTH_ERROR
        if not received.crc_ok:
            return E2EStatus.CRC_ERROR
        last = self._last
        if last is None:
            self._last = counter
            return E2EStatus.OK
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return E2EStatus.REPEATED
        self._last = counter
        return E2EStatus.OK if delta <= self.max_delta else E2EStatus.WRONG_SEQUENCE
