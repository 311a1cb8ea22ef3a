"""dbc/secoc.py: the authenticated GatewayCorrection. Genuine frames are accepted 100 % of the
time; forged, replayed and stale ones are dropped 100 % of the time."""

from __future__ import annotations

import math
import random
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import cast

import cantools.database.can as cantools_can
import pytest
from cantools.autosar.secoc import apply_authenticator
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms
from hypothesis import given, settings
from hypothesis import strategies as st

import dbc.secoc as secoc
from dbc import e2e
from dbc.codec import Codec, GatewayCorrection
from dbc.secoc import (
    ACCEPTANCE_WINDOW,
    DEVELOPMENT_KEY,
    FRAME_LENGTH,
    KEY_ENV,
    KEY_FILE_ENV,
    SECOC_DATA_ID,
    Authenticator,
    DevelopmentKeyWarning,
    SecOCError,
    SecOCKeyError,
    SecOCReceiver,
    SecOCSender,
    VerifyStatus,
    load_key,
    pack_authentic,
    unpack_authentic,
)

KEY = bytes.fromhex("000102030405060708090a0b0c0d0e0f")
DATA_IDS = Codec.default().data_ids(GatewayCorrection)
RFC4493_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710"
)

#: the proposed DBC definition of the secured GatewayCorrection (docs/issue9/secoc.md)
PROPOSED_DBC = """VERSION ""
BU_: GATEWAY EPS_ACTUATOR SIM
BO_ 256 GatewayCorrection: 8 GATEWAY
 SG_ GWC_CRC : 0|8@1+ (1,0) [0|255] "" EPS_ACTUATOR
 SG_ GWC_Counter : 8|4@1+ (1,0) [0|15] "" EPS_ACTUATOR
 SG_ GWC_Active : 12|1@1+ (1,0) [0|1] "" EPS_ACTUATOR
 SG_ GWC_CorrectionAngle : 13|11@1- (0.005,0) [-5.12|5.115] "deg" EPS_ACTUATOR
 SG_ GWC_SyncCycle : 24|8@1+ (1,0) [0|255] "" EPS_ACTUATOR,SIM
 SG_ GWC_Freshness : 32|8@1+ (1,0) [0|255] "" EPS_ACTUATOR
 SG_ GWC_MAC : 47|24@0+ (1,0) [0|16777215] "" EPS_ACTUATOR
"""


def proposed_message() -> cantools_can.Message:
    db = cantools_can.Database()
    db.add_dbc_string(PROPOSED_DBC)
    return db.get_message_by_name("GatewayCorrection")


def authentic(i: int) -> bytearray:
    angle_rad = math.radians(4.0 * math.sin(i / 50.0))
    return pack_authentic(i % 16, i % 7 != 0, angle_rad, i % 256, DATA_IDS)


def genuine_frames(n: int, start: int = 0) -> list[bytearray]:
    sender = SecOCSender(Authenticator(KEY), freshness=start)
    return [sender.secure(authentic(i)) for i in range(n)]


# --- the MAC -----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("length", "expected"),
    [  # RFC 4493 section 4, examples 1-4
        (0, "bb1d6929e95937287fa37d129b756746"),
        (16, "070a16b46b4d4144f79bdd9dd04a287c"),
        (40, "dfa66747de9ae63030ca32611497c827"),
        (64, "51f0bebf7e3b9d92fc49741779363cfe"),
    ],
)
def test_cmac_is_rfc4493(length: int, expected: str) -> None:
    assert Authenticator(DEVELOPMENT_KEY).cmac(RFC4493_MESSAGE[:length]).hex() == expected


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=40), st.binary(min_size=16, max_size=16))
def test_the_copied_context_agrees_with_a_fresh_one(message: bytes, key: bytes) -> None:
    auth = Authenticator(key)
    auth.cmac(b"an earlier message must leave no trace")
    reference = cmac.CMAC(algorithms.AES(key))
    reference.update(message)
    assert auth.cmac(message) == reference.finalize()


def test_the_frame_is_what_cantools_secoc_builds() -> None:
    """Our layout is cantools' SecOC layout: authentic PDU || FV low bits || MAC high bits."""
    message = proposed_message()
    specifics = AutosarMessageSpecifics()
    specifics._secoc = AutosarSecOCProperties(
        auth_algorithm_name="AES-128-CMAC",
        freshness_algorithm_name="counter",
        payload_length=4,
        data_id=SECOC_DATA_ID,
        auth_tx_bit_length=24,
        freshness_bit_length=64,
        freshness_tx_bit_length=8,
    )
    message.autosar = specifics
    auth = Authenticator(KEY)
    sender = SecOCSender(auth, freshness=1000)
    for i in range(300):
        pdu = authentic(i)
        ours = sender.secure(pdu)
        theirs = apply_authenticator(
            bytes(pdu) + bytes(4), message, lambda _m, data, _fv: auth.cmac(bytes(data)), 1000 + i
        )
        assert ours == theirs


def test_the_proposed_dbc_decodes_our_frames() -> None:
    message = proposed_message()
    auth = Authenticator(KEY)
    sender = SecOCSender(auth, freshness=0x1234)
    pdu = pack_authentic(5, True, math.radians(-3.21), 77, DATA_IDS)
    frame = sender.secure(pdu)
    signals = cast(Mapping[str, float], message.decode(bytes(frame), decode_choices=False))
    assert signals["GWC_Counter"] == 5 and signals["GWC_Active"] == 1
    assert signals["GWC_CorrectionAngle"] == pytest.approx(-3.21)
    assert signals["GWC_SyncCycle"] == 77 and signals["GWC_Freshness"] == 0x34
    assert signals["GWC_MAC"] == int.from_bytes(auth.truncated_mac(pdu, 0x1234), "big")


# --- the authentic PDU -------------------------------------------------------------------


def test_authentic_pdu_round_trip() -> None:
    pdu = pack_authentic(11, True, math.radians(2.5), 200, DATA_IDS)
    fields = unpack_authentic(pdu, DATA_IDS)
    assert (fields.counter, fields.active, fields.sync_cycle, fields.crc_ok) == (
        11,
        True,
        200,
        True,
    )
    assert math.degrees(fields.delta_correction_rad) == pytest.approx(2.5)


def test_angle_resolution_saturation_and_exact_zero() -> None:
    def round_trip(deg: float) -> float:
        pdu = pack_authentic(0, True, math.radians(deg), 0, DATA_IDS)
        return math.degrees(unpack_authentic(pdu, DATA_IDS).delta_correction_rad)

    assert round_trip(0.0) == 0.0  # the paper's exact-zero correction survives the wire
    assert round_trip(1.2345) == pytest.approx(1.235)
    assert round_trip(5.0) == pytest.approx(5.0) and round_trip(-5.0) == pytest.approx(-5.0)
    assert round_trip(90.0) == pytest.approx(5.115) and round_trip(-90.0) == pytest.approx(-5.12)
    with pytest.raises(SecOCError, match="finite"):
        pack_authentic(0, True, math.nan, 0, DATA_IDS)


def test_the_e2e_crc_covers_the_authentic_pdu() -> None:
    pdu = pack_authentic(3, True, 0.01, 9, DATA_IDS)
    assert e2e.crc_ok(pdu, DATA_IDS)
    pdu[2] ^= 0x01
    assert not unpack_authentic(pdu, DATA_IDS).crc_ok


# --- genuine frames: 100 % accepted ------------------------------------------------------


def test_every_genuine_frame_of_a_long_run_is_accepted_across_freshness_wraps() -> None:
    frames = genuine_frames(5000, start=(1 << 32) - 2000)  # the 8-bit value wraps ~20 times
    receiver = SecOCReceiver(Authenticator(KEY), last_freshness=(1 << 32) - 2001)
    assert all(receiver.verify(f) is VerifyStatus.OK for f in frames)
    assert receiver.last_freshness == (1 << 32) - 2000 + 4999
    assert receiver.counts[VerifyStatus.OK] == 5000 and receiver.consecutive_failures == 0


def test_a_fresh_receiver_expects_freshness_zero() -> None:
    receiver = SecOCReceiver(Authenticator(KEY))
    assert [receiver.verify(f) for f in genuine_frames(3)] == [VerifyStatus.OK] * 3


@settings(max_examples=100, deadline=None)
@given(st.lists(st.integers(0, ACCEPTANCE_WINDOW - 1), max_size=60))
def test_genuine_frames_after_losses_within_the_window_are_accepted(gaps: list[int]) -> None:
    sender = SecOCSender(Authenticator(KEY), freshness=250)
    receiver = SecOCReceiver(Authenticator(KEY), last_freshness=249)
    for i, gap in enumerate(gaps):
        for _ in range(gap):
            sender.secure(authentic(i))  # lost on the bus
        assert receiver.verify(sender.secure(authentic(i))) is VerifyStatus.OK
    assert receiver.last_freshness == sender.freshness - 1


def test_losses_beyond_the_window_are_stale_until_resynchronised() -> None:
    frames = genuine_frames(100)
    receiver = SecOCReceiver(Authenticator(KEY))
    assert receiver.verify(frames[0]) is VerifyStatus.OK
    assert receiver.verify(frames[1 + ACCEPTANCE_WINDOW]) is VerifyStatus.STALE
    assert receiver.verify(frames[ACCEPTANCE_WINDOW]) is VerifyStatus.OK  # 15 skipped
    receiver.resynchronise(60)
    assert receiver.verify(frames[61]) is VerifyStatus.OK


# --- forged frames: 100 % dropped --------------------------------------------------------


def test_an_e2e_valid_forgery_with_the_next_counter_is_dropped() -> None:
    """The attack of issue 9: right CRC, next alive counter, right sync cycle, any angle."""
    frames = genuine_frames(50)
    receiver = SecOCReceiver(Authenticator(KEY))
    rng = random.Random(9)
    for i, frame in enumerate(frames):
        forged_pdu = pack_authentic(i % 16, True, math.radians(5.0), i % 256, DATA_IDS)
        fake_mac = rng.randbytes(3)
        for fv_low in {frame[4], (frame[4] + 1) & 0xFF}:
            forged = forged_pdu + bytes([fv_low]) + fake_mac
            assert e2e.crc_ok(forged[:4], DATA_IDS)
            assert receiver.verify(forged) is not VerifyStatus.OK
        assert receiver.verify(frame) is VerifyStatus.OK  # the genuine stream is unharmed


def test_forgeries_under_another_key_are_dropped() -> None:
    attacker = SecOCSender(Authenticator(DEVELOPMENT_KEY))
    receiver = SecOCReceiver(Authenticator(KEY))
    results = [receiver.verify(attacker.secure(authentic(i))) for i in range(20_000)]
    assert VerifyStatus.OK not in results
    assert receiver.consecutive_failures == 20_000


def test_every_single_bit_flip_is_dropped() -> None:
    auth = Authenticator(KEY)
    frames = genuine_frames(40)
    for n, frame in enumerate(frames):
        for bit in range(8 * FRAME_LENGTH):
            receiver = SecOCReceiver(auth, last_freshness=n - 1)
            tampered = bytearray(frame)
            tampered[bit // 8] ^= 1 << (bit % 8)
            assert receiver.verify(tampered) is not VerifyStatus.OK, (n, bit)
            assert receiver.last_freshness == n - 1


@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=0, max_size=12))
def test_random_frames_are_dropped(data: bytes) -> None:
    receiver = SecOCReceiver(Authenticator(KEY))
    assert receiver.verify(data) is not VerifyStatus.OK
    assert receiver.last_freshness == -1


# --- replayed and stale frames: 100 % dropped --------------------------------------------


def test_replaying_the_last_frame_is_dropped() -> None:
    frames = genuine_frames(10)
    receiver = SecOCReceiver(Authenticator(KEY))
    for frame in frames:
        assert receiver.verify(frame) is VerifyStatus.OK
        assert receiver.verify(frame) is VerifyStatus.REPLAYED


def test_replaying_a_whole_recording_later_is_dropped_entirely() -> None:
    frames = genuine_frames(3000)
    receiver = SecOCReceiver(Authenticator(KEY))
    assert all(receiver.verify(f) is VerifyStatus.OK for f in frames[:1500])
    # a canplayer-style replay of everything recorded so far, in order, then shuffled
    replays = frames[:1500] + random.Random(1).sample(frames[:1500], 1500)
    results = [receiver.verify(f) for f in replays]
    assert VerifyStatus.OK not in results
    assert set(results) <= {VerifyStatus.REPLAYED, VerifyStatus.AUTH_FAILED, VerifyStatus.STALE}
    assert all(receiver.verify(f) is VerifyStatus.OK for f in frames[1500:])  # still in sync


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 600), st.integers(1, 600))
def test_any_older_frame_is_dropped(accepted: int, age: int) -> None:
    frames = genuine_frames(accepted + 1)
    receiver = SecOCReceiver(Authenticator(KEY), last_freshness=accepted)
    old = max(0, accepted + 1 - age)
    assert receiver.verify(frames[old]) is not VerifyStatus.OK
    assert receiver.last_freshness == accepted


def test_a_delayed_frame_released_after_newer_ones_is_dropped() -> None:
    frames = genuine_frames(6)
    receiver = SecOCReceiver(Authenticator(KEY))
    held_back = frames[2]
    for f in frames[:2] + frames[3:]:
        assert receiver.verify(f) is VerifyStatus.OK
    assert receiver.verify(held_back) is VerifyStatus.REPLAYED


def test_classification_of_freshness_outside_the_window() -> None:
    receiver = SecOCReceiver(Authenticator(KEY), last_freshness=1000)
    frame = bytearray(genuine_frames(1)[0])
    for skipped, expected in [(ACCEPTANCE_WINDOW, "STALE"), (127, "STALE"), (128, "REPLAYED")]:
        frame[4] = (1001 + skipped) & 0xFF
        assert receiver.verify(frame).name == expected
    assert receiver.counts[VerifyStatus.STALE] == 2 and receiver.consecutive_failures == 3


def test_wrong_length_is_dropped() -> None:
    receiver = SecOCReceiver(Authenticator(KEY))
    assert receiver.verify(genuine_frames(1)[0][:7]) is VerifyStatus.LENGTH_ERROR


# --- keys --------------------------------------------------------------------------------


def test_key_from_the_environment_as_hex() -> None:
    assert load_key(environ={KEY_ENV: KEY.hex().upper()}) == KEY


def test_key_from_a_file_named_in_the_environment(tmp_path: Path) -> None:
    hex_file = tmp_path / "key.hex"
    hex_file.write_text(f"  {KEY.hex()}\n")
    assert load_key(environ={KEY_FILE_ENV: str(hex_file)}) == KEY
    raw_file = tmp_path / "key.bin"
    raw_file.write_bytes(b"\xff" * 16)
    assert load_key(raw_file) == b"\xff" * 16


def test_an_explicit_path_wins_over_the_environment(tmp_path: Path) -> None:
    path = tmp_path / "key.hex"
    path.write_text(KEY.hex())
    assert load_key(path, environ={KEY_ENV: "ff" * 16}) == KEY


def test_a_bad_key_says_what_was_expected_without_showing_it(tmp_path: Path) -> None:
    with pytest.raises(SecOCKeyError, match=r"expected 32 hex digits .* in RDA_SECOC_KEY") as err:
        load_key(environ={KEY_ENV: "abcdef"})
    assert "abcdef" not in str(err.value)
    with pytest.raises(SecOCKeyError, match="not all hex digits"):
        load_key(environ={KEY_ENV: "zz" * 16})
    with pytest.raises(SecOCKeyError, match="cannot read the SecOC key file"):
        load_key(tmp_path / "missing")


def test_sixteen_characters_of_text_are_not_taken_for_a_raw_key(tmp_path: Path) -> None:
    """A mistyped hex key (15 digits and a newline) and a 16-letter word were each taken
    as 16 raw bytes, silently. The environment's key is text: hex only."""
    typo = tmp_path / "typo.hex"
    typo.write_text(KEY.hex()[:15] + "\n")
    with pytest.raises(SecOCKeyError, match=r"expected 32 hex digits .* but got 15 characters"):
        load_key(typo)
    with pytest.raises(SecOCKeyError, match="not all hex digits"):
        load_key(environ={KEY_ENV: "passwordpassword"})
    word = tmp_path / "word.key"
    word.write_bytes(b"passwordpassword")
    with pytest.raises(SecOCKeyError, match="not all hex digits"):
        load_key(word)
    raw = tmp_path / "raw.key"  # random bytes: not text
    raw.write_bytes(bytes(range(0x80, 0x90)))
    assert load_key(raw) == bytes(range(0x80, 0x90))


def test_the_development_key_warns_once_per_process(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(secoc, "_development_key_warned", False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert load_key(environ={}) == DEVELOPMENT_KEY
        assert load_key(environ={}) == DEVELOPMENT_KEY
    assert [w.category for w in caught] == [DevelopmentKeyWarning]
    assert KEY_ENV in str(caught[0].message)


# --- programming errors ------------------------------------------------------------------


def test_configuration_errors() -> None:
    auth = Authenticator(KEY)
    with pytest.raises(SecOCError, match="16-byte"):
        Authenticator(b"short")
    with pytest.raises(SecOCError, match="16-bit"):
        Authenticator(KEY, data_id=0x10000)
    with pytest.raises(SecOCError, match="acceptance window"):
        SecOCReceiver(auth, acceptance_window=129)
    with pytest.raises(SecOCError, match="4-byte authentic PDU"):
        SecOCSender(auth).secure(bytes(5))
    with pytest.raises(SecOCError, match="freshness value in"):
        SecOCSender(auth, freshness=-1)
    with pytest.raises(SecOCError, match="exhausted"):
        sender = SecOCSender(auth, freshness=(1 << 64) - 1)
        sender.secure(bytes(4))
        sender.secure(bytes(4))


def test_the_layout_note_carries_the_tested_dbc() -> None:
    note = (Path(__file__).parent.parent / "docs" / "issue9" / "secoc.md").read_text()
    for line in PROPOSED_DBC.splitlines():
        if line.startswith((" SG_", "BO_")):
            assert line.strip() in note, line
