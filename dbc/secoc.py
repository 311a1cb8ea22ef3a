"""An AUTOSAR-SecOC-style authenticated GatewayCorrection: truncated freshness and AES-CMAC.

E2E (:mod:`dbc.e2e`) protects against faults, not attackers: anyone can compute the CRC from
the DBC's Data IDs. SecOC (AUTOSAR SWS SecureOnboardCommunication) adds a message
authentication code over the payload and a freshness value, with a key the attacker does not
have. This module is that, for the one frame that steers the car.

Layout of the secured 8-byte frame (SecOC profile 1 shape, "24Bit-CMAC-8Bit-FV")::

    byte  0        1                 2           3           4          5   6   7
          GWC_CRC  ctr(0-3) act(4)   angle       GWC_Sync    GWC_Fresh  GWC_MAC (24 bits,
                   angle(5-7)        (bits 3-10) Cycle       (FV low 8) most significant
          |------- authentic PDU (E2E-protected), 4 bytes ---------|    bits of the CMAC)

* authentic PDU, bytes 0..3: the E2E profile 2 header (CRC in byte 0, alive counter in the low
  nibble of byte 1) over bytes 1..3, ``GWC_Active`` at bit 12, ``GWC_CorrectionAngle`` at bits
  13..23 (11 bits signed, 0.005 deg, +-5.12 deg: the actuator's +-5 deg fits), and
  ``GWC_SyncCycle`` in byte 3, unchanged;
* byte 4: the 8 least significant bits of the 64-bit freshness value;
* bytes 5..7: the 24 most significant bits of ``AES-128-CMAC(key, DataID || authentic PDU ||
  full freshness value)`` (SWS SecOC's Data-To-Authenticator; NIST SP 800-38B / RFC 4493
  CMAC; SecOC truncates to the most significant bits). DataID is 16 bits, the freshness value
  64 bits, both big-endian.

This is byte for byte what cantools' own SecOC helper (:mod:`cantools.autosar.secoc`) builds for
a message with ``payload_length=4``, ``freshness_tx_bit_length=8``,
``auth_tx_bit_length=24``, ``freshness_bit_length=64`` (the tests check it). That helper is not
used at run time: SecOC properties come only from ARXML (a DBC cannot carry them), it packs with
pure-Python bitstruct, it verifies by re-encoding and comparing with ``==`` (not in constant
time), and it has no freshness value manager; what is left, the packing, is two slices here.

Freshness: each side keeps the full value. The sender increments it once per frame. The
receiver reconstructs the full value from the 8 transmitted bits as the smallest value above the
last accepted one with those low bits, and accepts a frame only if

1. fewer than ``acceptance_window`` frames were skipped (else :attr:`VerifyStatus.STALE`);
2. the freshness is ahead of the last accepted one (low bits of up to 128 frames behind it:
   :attr:`VerifyStatus.REPLAYED`);
3. the truncated MAC matches, compared in constant time (else :attr:`VerifyStatus.AUTH_FAILED`).

Only then does the last accepted freshness move. Every candidate freshness is above the last
accepted one while a MAC binds a frame to the freshness it was sent with, so no recorded frame
can ever be accepted again, whatever its low bits: an old frame whose low bits fall inside
the window is dropped as AUTH_FAILED instead of REPLAYED. A 24-bit MAC leaves a forger a
2^-24 chance per frame; the receiver counts consecutive failures, for the node to react to a
flood of them.

Key: :func:`load_key` reads ``RDA_SECOC_KEY`` (32 hex digits) or the file named by
``RDA_SECOC_KEY_FILE`` (hex, or 16 raw bytes), else falls back to :data:`DEVELOPMENT_KEY`, the
public test key of RFC 4493, with a :class:`DevelopmentKeyWarning` once per process.

Speed: the key is set up once per :class:`Authenticator` (``cryptography``'s CMAC context, AES
key schedule and subkeys included); each MAC works on a copy of that context, about 0.3 us
against 1.3 us for a new context per message. The 14-byte message is one AES block
(``benchmarks/bench_secoc.py`` measures sign and verify).
"""

from __future__ import annotations

import enum
import hmac
import math
import os
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Final, NamedTuple

from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from dbc import e2e
from dbc.lockstep import wire_cycle
from rda_base.errors import ConfigError
from rda_base.units import DEG_PER_RAD, RAD_PER_DEG

__all__ = [
    "ACCEPTANCE_WINDOW",
    "ANGLE_BITS",
    "ANGLE_SCALE_DEG",
    "AUTHENTIC_LENGTH",
    "DEVELOPMENT_KEY",
    "FRAME_LENGTH",
    "FRESHNESS_BITS",
    "FRESHNESS_TX_BITS",
    "KEY_ENV",
    "KEY_FILE_ENV",
    "MAC_TX_BITS",
    "SECOC_DATA_ID",
    "AuthenticPayload",
    "Authenticator",
    "DevelopmentKeyWarning",
    "SecOCError",
    "SecOCKeyError",
    "SecOCReceiver",
    "SecOCSender",
    "VerifyStatus",
    "load_key",
    "pack_authentic",
    "unpack_authentic",
]

FRAME_LENGTH: Final = 8  #: classic CAN, DLC 8
AUTHENTIC_LENGTH: Final = 4  #: bytes 0..3: the authentic (E2E-protected) PDU
FRESHNESS_TX_BITS: Final = 8  #: byte 4: the freshness value's least significant bits
MAC_TX_BITS: Final = 24  #: bytes 5..7: the CMAC's most significant bits
FRESHNESS_BITS: Final = 64  #: the full freshness value each side keeps
SECOC_DATA_ID: Final = 0x0100  #: SecOCDataId of GatewayCorrection (its CAN identifier)
#: frames the receiver lets be lost in a row and still accepts the next one
ACCEPTANCE_WINDOW: Final = 16

#: GWC_CorrectionAngle in the secured layout: 11 bits signed at bits 13..23, 0.005 deg a bit
ANGLE_BITS: Final = 11
ANGLE_SCALE_DEG: Final = 0.005
ANGLE_START_BIT: Final = 13
ACTIVE_BIT: Final = 12
SYNC_BYTE: Final = 3

KEY_ENV: Final = "RDA_SECOC_KEY"
KEY_FILE_ENV: Final = "RDA_SECOC_KEY_FILE"
#: RFC 4493's example AES-128 key: public, so good for nothing but development
DEVELOPMENT_KEY: Final = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")

_FRESH_TX_MASK: Final = (1 << FRESHNESS_TX_BITS) - 1
_FRESH_TX_MODULO: Final = 1 << FRESHNESS_TX_BITS
_MAC_TX_BYTES: Final = MAC_TX_BITS // 8
_ANGLE_MIN: Final = -(1 << (ANGLE_BITS - 1))
_ANGLE_MAX: Final = (1 << (ANGLE_BITS - 1)) - 1


class SecOCError(ValueError):
    """A SecOC call or configuration that makes no sense (a programming error)."""


class SecOCKeyError(SecOCError, ConfigError):
    """The key could not be loaded: says where it looked and what it expected (bad user
    configuration: the command line reports it in one line, exit status 2)."""


class DevelopmentKeyWarning(UserWarning):
    """The built-in development key is in use: the link authenticates nothing."""


_development_key_warned = False


def _parse_key(text_or_raw: bytes, where: str, raw: bool = True) -> bytes:
    """``raw``: 16 bytes may be the key itself (a key file), unless they read as text: a
    mistyped hex key (15 digits and a newline, ``passwordpassword``) was taken as one."""
    if raw and len(text_or_raw) == 16 and not _is_text(text_or_raw):
        return bytes(text_or_raw)
    text = text_or_raw.decode("ascii", errors="replace").strip()
    if len(text) != 32 or not _is_hex(text.encode()):
        # never echo the key material itself
        raise SecOCKeyError(
            f"expected 32 hex digits (a 128-bit AES key) in {where}, "
            f"but got {len(text)} characters"
            + ("" if _is_hex(text.encode()) else " that are not all hex digits")
        )
    return bytes.fromhex(text)


def _is_hex(data: bytes) -> bool:
    return all(c in b"0123456789abcdefABCDEF" for c in data)


def _is_text(data: bytes) -> bool:
    """Printable ASCII and whitespace only (a random 16-byte key is that once in ~10^7)."""
    return all(0x20 <= c < 0x7F or c in b"\t\n\r" for c in data)


def load_key(path: str | Path | None = None, environ: Mapping[str, str] | None = None) -> bytes:
    """The 128-bit SecOC key: from ``path``, else ``RDA_SECOC_KEY``, else the file named by
    ``RDA_SECOC_KEY_FILE``, else :data:`DEVELOPMENT_KEY` (warning once per process).

    ``RDA_SECOC_KEY`` holds 32 hex digits. A key file holds 32 hex digits (whitespace around
    them is ignored) or 16 raw bytes; 16 bytes that read as text (printable ASCII) are taken
    as a mistyped hex key and rejected.

    Raises
    ------
    SecOCKeyError
        If a key is given but is not 128 bits, or the file cannot be read.
    """
    global _development_key_warned
    env = os.environ if environ is None else environ
    if path is None and env.get(KEY_ENV):
        return _parse_key(env[KEY_ENV].encode(), KEY_ENV, raw=False)  # text: hex only
    if path is None and env.get(KEY_FILE_ENV):
        path = env[KEY_FILE_ENV]
    if path is not None:
        try:
            data = Path(path).read_bytes()
        except OSError as err:
            raise SecOCKeyError(f"cannot read the SecOC key file {str(path)!r}: {err}") from err
        return _parse_key(data, f"the key file {str(path)!r}")
    if not _development_key_warned:
        _development_key_warned = True
        warnings.warn(
            f"SecOC uses the built-in development key (RFC 4493's public example key): the "
            f"actuator link is not protected. Set {KEY_ENV} or {KEY_FILE_ENV}.",
            DevelopmentKeyWarning,
            stacklevel=2,
        )
    return DEVELOPMENT_KEY


class Authenticator:
    """AES-128-CMAC over ``DataID || authentic PDU || freshness`` with a precomputed key.

    Parameters
    ----------
    key
        16 bytes.
    data_id
        SecOCDataId, 16 bits.

    >>> auth = Authenticator(DEVELOPMENT_KEY)
    >>> len(auth.truncated_mac(bytes(4), 0))
    3
    """

    __slots__ = ("_cmac", "_prefix", "data_id")

    def __init__(self, key: bytes, data_id: int = SECOC_DATA_ID) -> None:
        if len(key) != 16:
            raise SecOCError(f"expected a 16-byte AES-128 key, but got {len(key)} bytes")
        if not 0 <= data_id <= 0xFFFF:
            raise SecOCError(f"expected a 16-bit SecOC Data ID, but got {data_id!r}")
        self.data_id = data_id
        self._prefix = data_id.to_bytes(2, "big")
        # keyed once (AES key schedule, CMAC subkeys); each message works on a copy
        self._cmac = cmac.CMAC(algorithms.AES(key))

    def mac(self, authentic: bytes | bytearray, freshness: int) -> bytes:
        """The full 16-byte CMAC of one frame's Data-To-Authenticator."""
        return self.cmac(self._prefix + bytes(authentic) + freshness.to_bytes(8, "big"))

    def cmac(self, message: bytes) -> bytes:
        """AES-128-CMAC (RFC 4493) of any message, from a copy of the keyed context."""
        context = self._cmac.copy()
        context.update(message)
        return context.finalize()

    def truncated_mac(self, authentic: bytes | bytearray, freshness: int) -> bytes:
        """The transmitted part: the CMAC's :data:`MAC_TX_BITS` most significant bits."""
        return self.mac(authentic, freshness)[:_MAC_TX_BYTES]


class SecOCSender:
    """The transmitting side: full freshness value, incremented once per frame.

    Parameters
    ----------
    freshness
        The freshness value of the first frame. It must never repeat under one key: a node that
        restarts must resume above every value it ever sent (see the layout note).
    """

    __slots__ = ("authenticator", "freshness")

    def __init__(self, authenticator: Authenticator, freshness: int = 0) -> None:
        _check_freshness(freshness)
        self.authenticator = authenticator
        self.freshness = freshness  #: the value the next frame carries

    def secure(self, authentic: bytes | bytearray) -> bytearray:
        """The 8-byte secured frame for a 4-byte authentic PDU; advances the freshness."""
        if len(authentic) != AUTHENTIC_LENGTH:
            raise SecOCError(
                f"expected a {AUTHENTIC_LENGTH}-byte authentic PDU, but got {len(authentic)} bytes"
            )
        fv = self.freshness
        if fv >= 1 << FRESHNESS_BITS:
            raise SecOCError("the 64-bit freshness value is exhausted: change the key")
        frame = bytearray(authentic)
        frame.append(fv & _FRESH_TX_MASK)
        frame += self.authenticator.truncated_mac(authentic, fv)
        self.freshness = fv + 1
        return frame


class VerifyStatus(enum.Enum):
    """What the receiver concluded about one frame; only OK may be used."""

    OK = "ok"
    AUTH_FAILED = "auth_failed"  #: the MAC does not match: forged or corrupted
    REPLAYED = "replayed"  #: freshness not ahead of the last accepted frame: an old frame
    STALE = "stale"  #: freshness beyond the acceptance window: cannot be placed
    LENGTH_ERROR = "length_error"  #: not an 8-byte frame


class SecOCReceiver:
    """The receiving side's freshness value manager and verification.

    Parameters
    ----------
    last_freshness
        The last accepted full freshness value; -1 (the default) expects the sender's first
        frame to carry 0. A receiver that restarts must not fall back to -1 under the same
        key: it would accept a recording of the previous run from its start. Persist this
        value, or resynchronise from an authenticated full freshness value.
    acceptance_window
        Frames that may be lost in a row, 1..128: a frame is accepted if at most
        ``acceptance_window - 1`` frames were skipped since the last accepted one. Freshness up
        to 127 frames *behind* is classified REPLAYED, the rest STALE; both are dropped.
    """

    __slots__ = (
        "acceptance_window",
        "authenticator",
        "consecutive_failures",
        "counts",
        "last_freshness",
    )

    def __init__(
        self,
        authenticator: Authenticator,
        last_freshness: int = -1,
        acceptance_window: int = ACCEPTANCE_WINDOW,
    ) -> None:
        if not 1 <= acceptance_window <= _FRESH_TX_MODULO // 2:
            raise SecOCError(
                f"expected an acceptance window in [1, {_FRESH_TX_MODULO // 2}], "
                f"but got {acceptance_window!r}"
            )
        if last_freshness != -1:
            _check_freshness(last_freshness)
        self.authenticator = authenticator
        self.acceptance_window = acceptance_window
        self.last_freshness = last_freshness
        self.counts: dict[VerifyStatus, int] = dict.fromkeys(VerifyStatus, 0)
        #: failed verifications since the last accepted frame (a flood shows here)
        self.consecutive_failures = 0

    def resynchronise(self, last_freshness: int) -> None:
        """Set the last accepted freshness, e.g. from an authenticated full-value sync."""
        if last_freshness != -1:
            _check_freshness(last_freshness)
        self.last_freshness = last_freshness

    def freshness_of(self, frame: bytes | bytearray) -> int:
        """The full freshness value the receiver would verify this frame with."""
        expected = self.last_freshness + 1
        return expected + ((frame[AUTHENTIC_LENGTH] - expected) & _FRESH_TX_MASK)

    def verify(self, frame: bytes | bytearray) -> VerifyStatus:
        """Verify one received frame; on OK its bytes 0..3 are authentic and fresh."""
        status = self._verify(frame)
        self.counts[status] += 1
        if status is VerifyStatus.OK:
            self.consecutive_failures = 0
        else:
            self.consecutive_failures += 1
        return status

    def _verify(self, frame: bytes | bytearray) -> VerifyStatus:
        if len(frame) != FRAME_LENGTH:
            return VerifyStatus.LENGTH_ERROR
        expected = self.last_freshness + 1
        skipped = (frame[AUTHENTIC_LENGTH] - expected) & _FRESH_TX_MASK
        if skipped >= self.acceptance_window:
            behind = skipped >= _FRESH_TX_MODULO // 2  # up to 128 frames behind the last
            return VerifyStatus.REPLAYED if behind else VerifyStatus.STALE
        freshness = expected + skipped
        authentic = frame[:AUTHENTIC_LENGTH]
        mac = self.authenticator.truncated_mac(authentic, freshness)
        if not hmac.compare_digest(mac, bytes(frame[AUTHENTIC_LENGTH + 1 :])):
            return VerifyStatus.AUTH_FAILED
        self.last_freshness = freshness
        return VerifyStatus.OK


def _check_freshness(value: int) -> None:
    if not 0 <= value < 1 << FRESHNESS_BITS:
        raise SecOCError(f"expected a freshness value in [0, 2^{FRESHNESS_BITS}), but got {value}")


class AuthenticPayload(NamedTuple):
    """The fields of the authentic PDU (bytes 0..3) of the secured GatewayCorrection."""

    counter: int
    active: bool
    delta_correction_rad: float
    sync_cycle: int
    crc_ok: bool


def pack_authentic(
    counter: int,
    active: bool,
    delta_correction_rad: float,
    sync_cycle: int,
    data_ids: Sequence[int],
) -> bytearray:
    """The 4-byte authentic PDU of the proposed layout, E2E-protected over bytes 1..3.

    The angle saturates to the field's range (as the codec saturates) and rounds to 0.005 deg;
    NaN is a programming error. Once the DBC carries this layout the codec does this from the
    DBC; this helper pins the layout for the tests and the benchmark.
    """
    if not math.isfinite(delta_correction_rad):
        raise SecOCError(f"expected a finite correction angle, but got {delta_correction_rad!r}")
    raw = round(delta_correction_rad * DEG_PER_RAD / ANGLE_SCALE_DEG)
    raw = min(max(raw, _ANGLE_MIN), _ANGLE_MAX) & ((1 << ANGLE_BITS) - 1)
    bits = (
        (counter & e2e.COUNTER_MASK) << 8
        | int(bool(active)) << ACTIVE_BIT
        | raw << ANGLE_START_BIT
        | wire_cycle(sync_cycle) << (8 * SYNC_BYTE)
    )
    pdu = bytearray(bits.to_bytes(AUTHENTIC_LENGTH, "little"))
    e2e.protect(pdu, data_ids)
    return pdu


def unpack_authentic(pdu: bytes | bytearray, data_ids: Sequence[int]) -> AuthenticPayload:
    """Decode the authentic PDU (bytes 0..3 of a secured frame) and check its E2E CRC."""
    bits = int.from_bytes(bytes(pdu[:AUTHENTIC_LENGTH]), "little")
    raw = (bits >> ANGLE_START_BIT) & ((1 << ANGLE_BITS) - 1)
    if raw > _ANGLE_MAX:
        raw -= 1 << ANGLE_BITS
    return AuthenticPayload(
        counter=(bits >> 8) & e2e.COUNTER_MASK,
        active=bool((bits >> ACTIVE_BIT) & 1),
        delta_correction_rad=raw * ANGLE_SCALE_DEG * RAD_PER_DEG,
        sync_cycle=(bits >> (8 * SYNC_BYTE)) & 0xFF,
        crc_ok=e2e.crc_ok(bytes(pdu[:AUTHENTIC_LENGTH]), data_ids),
    )
