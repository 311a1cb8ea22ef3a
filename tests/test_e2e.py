"""AUTOSAR E2E profile 2: sender counter and receiver state machine."""

from __future__ import annotations

import doctest
from dataclasses import dataclass

import pytest
from cantools.autosar.end_to_end import compute_profile2_crc

import dbc.e2e
from dbc.codec import Codec, SteeringAngle
from dbc.e2e import Counter, E2EReceiver, E2EStatus, crc, parse_data_id_list


@dataclass(frozen=True)
class Rx:
    counter: int | None
    crc_ok: bool = True
    length_ok: bool = True


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec.default()


def statuses(receiver: E2EReceiver, counters: list[int]) -> list[E2EStatus]:
    return [receiver.check(Rx(c)) for c in counters]


def test_doctests() -> None:
    assert doctest.testmod(dbc.e2e).failed == 0


def test_crc_is_crc8_autosar_with_the_data_id_last() -> None:
    # CRC-8/AUTOSAR check value: "123456789" -> 0xDF. Profile 2 covers bytes 1.. then the Data ID.
    assert crc(b"\x00" + b"12345678", ord("9")) == 0xDF
    payload = bytes([0, 0x13, 1, 2, 3, 4, 5, 6])
    assert crc(payload, 0x42) == compute_profile2_crc(payload, 0x42)


def test_crc_needs_two_bytes() -> None:
    with pytest.raises(ValueError, match="2 bytes"):
        crc(b"\x00", 1)


def test_counter_wraps_at_15() -> None:
    counter = Counter()
    assert [counter.next() for _ in range(18)] == [*range(16), 0, 1]
    assert counter.value == 2
    counter = Counter(15)
    assert (counter.next(), counter.next()) == (15, 0)


@pytest.mark.parametrize("start", [-1, 16])
def test_counter_start_is_checked(start: int) -> None:
    with pytest.raises(ValueError, match="counter start"):
        Counter(start)


def test_consecutive_counters_are_ok_across_the_wrap() -> None:
    receiver = E2EReceiver()
    assert statuses(receiver, [13, 14, 15, 0, 1, 2]) == [E2EStatus.OK] * 6
    assert receiver.last_counter == 2


def test_first_frame_is_accepted_whatever_its_counter() -> None:
    for first in (0, 7, 15):
        receiver = E2EReceiver()
        assert receiver.last_counter is None
        assert receiver.check(Rx(first)) is E2EStatus.OK
        assert receiver.last_counter == first


def test_repeated_counter() -> None:
    receiver = E2EReceiver()
    assert statuses(receiver, [4, 4, 4, 5]) == [
        E2EStatus.OK,
        E2EStatus.REPEATED,
        E2EStatus.REPEATED,
        E2EStatus.OK,
    ]


def test_jump_is_wrong_sequence_then_resynchronises() -> None:
    receiver = E2EReceiver()
    assert statuses(receiver, [14, 0, 1]) == [
        E2EStatus.OK,
        E2EStatus.WRONG_SEQUENCE,  # 14 -> 0 skips 15
        E2EStatus.OK,
    ]


def test_max_delta_tolerates_lost_frames() -> None:
    receiver = E2EReceiver(max_delta=2)
    assert statuses(receiver, [15, 1, 4, 5]) == [
        E2EStatus.OK,
        E2EStatus.OK,  # one frame lost across the wrap
        E2EStatus.WRONG_SEQUENCE,  # two lost
        E2EStatus.OK,
    ]
    # A step of 15 is one step back: with max_delta 15, only a repeat is refused.
    receiver = E2EReceiver(max_delta=15)
    assert statuses(receiver, [3, 2, 2]) == [E2EStatus.OK, E2EStatus.OK, E2EStatus.REPEATED]


@pytest.mark.parametrize("max_delta", [0, 16])
def test_max_delta_is_checked(max_delta: int) -> None:
    with pytest.raises(ValueError, match="max_delta"):
        E2EReceiver(max_delta)


def test_errors_do_not_move_the_reference() -> None:
    receiver = E2EReceiver()
    assert receiver.check(Rx(3)) is E2EStatus.OK
    assert receiver.check(Rx(4, crc_ok=False)) is E2EStatus.CRC_ERROR
    assert receiver.check(Rx(4, length_ok=False, crc_ok=False)) is E2EStatus.LENGTH_ERROR
    assert receiver.check(Rx(None, length_ok=False, crc_ok=False)) is E2EStatus.LENGTH_ERROR
    assert receiver.check(None) is E2EStatus.NO_NEW_DATA
    assert receiver.last_counter == 3
    assert receiver.check(Rx(4)) is E2EStatus.OK


def test_reset_forgets_the_reference() -> None:
    receiver = E2EReceiver()
    statuses(receiver, [1, 2])
    receiver.reset()
    assert receiver.last_counter is None
    assert receiver.check(Rx(9)) is E2EStatus.OK


def test_only_ok_is_ok() -> None:
    assert [s for s in E2EStatus if s.ok] == [E2EStatus.OK]


def test_receiver_on_codec_frames(codec: Codec) -> None:
    sender, receiver = Counter(), E2EReceiver()
    messages = [codec.encode(SteeringAngle(0.001 * i), sender.next()) for i in range(40)]
    assert all(receiver.check(codec.decode(m)) is E2EStatus.OK for m in messages)

    assert receiver.check(codec.decode(messages[-1])) is E2EStatus.REPEATED
    lost_one = codec.encode(SteeringAngle(0.0), (sender.next(), sender.next())[1])
    assert receiver.check(codec.decode(lost_one)) is E2EStatus.WRONG_SEQUENCE

    flipped = codec.encode(SteeringAngle(0.0), sender.next())
    flipped.data[3] ^= 0x10
    assert receiver.check(codec.decode(flipped)) is E2EStatus.CRC_ERROR

    short = codec.encode(SteeringAngle(0.0), sender.next())
    short.data = short.data[:5]
    short.dlc = 5
    assert receiver.check(codec.decode(short)) is E2EStatus.LENGTH_ERROR


def test_data_id_list_parsing() -> None:
    text = " ".join(f"{i:02x}" for i in range(0xF0, 0x100))
    assert parse_data_id_list(text) == tuple(range(0xF0, 0x100))
    for bad in ("", "01 02", " ".join(["100"] * 16), " ".join(["zz"] * 16), "01 " * 17):
        with pytest.raises(ValueError, match="16 hex bytes"):
            parse_data_id_list(bad)


def test_crc_agrees_with_cantools_reference_implementation() -> None:
    """The fast C CRC (autosar-e2e) equals cantools' Profile 2 CRC on random payloads."""
    import random

    from cantools.autosar.end_to_end import compute_profile2_crc

    from dbc.e2e import crc

    rng = random.Random(7)
    for _ in range(5000):
        payload = bytes(rng.randrange(256) for _ in range(8))
        data_id = rng.randrange(256)
        assert crc(payload, data_id) == compute_profile2_crc(payload, data_id)


@pytest.mark.parametrize("length", [None, 4, 8])
@pytest.mark.parametrize("as_bytes", [False, True])
def test_protect_and_check_agree_with_cantools(length: int | None, as_bytes: bool) -> None:
    """protect() and crc_ok() (autosar-e2e's profile 2 in C) write and accept exactly the CRC
    cantools computes over the covered bytes, with the Data ID the counter picks; a flipped
    covered data bit fails, and bytes beyond ``length`` are not covered."""
    import random

    rng = random.Random(11)
    for _ in range(500):
        ids = [rng.randrange(256) for _ in range(16)]
        data_ids = bytes(ids) if as_bytes else tuple(ids)
        payload = bytearray(rng.randrange(256) for _ in range(8))
        dbc.e2e.protect(payload, data_ids, length)
        covered = bytes(payload[: length or 8])
        assert payload[0] == compute_profile2_crc(covered, ids[payload[1] & 0x0F])
        assert dbc.e2e.crc_ok(payload, data_ids, length)
        if length is not None and length < 8:
            payload[length] ^= 0x01
            assert dbc.e2e.crc_ok(payload, data_ids, length)
        bit = rng.randrange(16, 8 * (length or 8))  # a data bit: CRC-8 finds every one
        payload[bit // 8] ^= 1 << (bit % 8)
        assert not dbc.e2e.crc_ok(payload, data_ids, length)
