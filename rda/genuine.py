"""Which GatewayCorrection frames of a log its gateway sent: the actuator's SecOC check over
a whole log, for the replay and the log's report alike.

A log can hold corrections the gateway did not send: a third participant's (``rda run
--inject spoof``, ``replay``, a flood on the correction's ID; a bench's ``canplayer``). The
actuator refuses them with its SecOC receiver (:class:`dbc.secoc.SecOCReceiver`); here one
such receiver per gateway of the log (the log's start, and each restart) does the same, from
wherever that gateway's freshness started (a gateway with a freshness file does not start
at 0: :func:`recover_freshness`).
"""

from __future__ import annotations

from collections import deque
from typing import Final

import can

from dbc.codec import Codec, GatewayCorrection, GatewayMode, GatewayStatus, SimSync
from dbc.lockstep import wire_cycle
from dbc.secoc import AUTHENTIC_LENGTH, Authenticator, SecOCReceiver, VerifyStatus
from rda_base.errors import LogError

__all__ = [
    "ANSWER_LAG",
    "foreign_note",
    "gateway_restarts",
    "is_one_of",
    "recover_freshness",
    "says_off",
    "without_foreign_corrections",
]


def recover_freshness(
    authenticator: Authenticator, frame: bytes, search_blocks: int = 1 << 16
) -> int:
    """The full freshness value a logged secured frame was sent with, found from its MAC.

    The frame carries the value's low 8 bits; the candidates ``low + 256 j`` are tried until
    one reproduces the frame's MAC (a gateway started with a freshness file does not start at
    0). Raises LogError if none of the first ``search_blocks`` does: the log was made with
    another key.
    """
    authentic, low, mac = frame[:AUTHENTIC_LENGTH], frame[AUTHENTIC_LENGTH], frame[5:8]
    for j in range(search_blocks):
        fv = low + 256 * j
        if authenticator.truncated_mac(authentic, fv) == mac:
            return fv
    raise LogError(
        "the log's GatewayCorrection MACs do not match this SecOC key: expected the key the "
        "gateway ran with, in $RDA_SECOC_KEY or $RDA_SECOC_KEY_FILE (the nodes' "
        "--secoc-key-file)"
    )


#: how many SimSyncs back a gateway's first correction may answer (a late answer over a hub)
ANSWER_LAG: Final = 4


def without_foreign_corrections(
    frames: list[can.Message], codec: Codec, authenticator: Authenticator, tries: int = 3
) -> tuple[list[can.Message], list[int]]:
    """The log without the GatewayCorrection frames its gateway did not send, and where they
    were: a third participant's (``rda run --inject spoof``, ``replay``: forged, or genuine
    frames sent again), found as the actuator finds them, by a SecOC receiver
    (:class:`dbc.secoc.SecOCReceiver`) that refuses them.

    Each gateway (the log's start, and each restart: :func:`gateway_restarts`) gets its own
    receiver, started at the freshness of its first correction (:func:`recover_freshness`):
    the first whose MAC verifies among those that answer one of the last :data:`ANSWER_LAG`
    SimSyncs (in a lock-step log; a wall-clock log has none). A frame recorded earlier and
    sent again answers an old one, and would start the receiver behind the gateway.
    LogError if none of a gateway's first ``tries`` such corrections verifies: the log was
    made with another key. Unsecured corrections are all kept.
    """
    correction_id, sync_id = codec.frame_id(GatewayCorrection), codec.frame_id(SimSync)
    if not codec.secured(GatewayCorrection):
        return frames, []
    restarts = gateway_restarts(frames, codec)
    lock_step = any(is_one_of(m, (sync_id,)) for m in frames)  # else no answers to look at
    receiver: SecOCReceiver | None = None
    failed = 0
    recent: deque[int] = deque(maxlen=ANSWER_LAG)  # the wire cycles of the last SimSyncs
    foreign: list[int] = []
    for i, msg in enumerate(frames):
        if i in restarts:
            receiver, failed = None, 0
        if not is_one_of(msg, (correction_id, sync_id)):
            continue
        if msg.arbitration_id == sync_id:
            sync = codec.decode(msg)
            if sync is not None and sync.ok and isinstance(sync.frame, SimSync):
                recent.append(wire_cycle(sync.frame.cycle))
            continue
        data = bytes(msg.data)
        if receiver is None:
            decoded = codec.decode(msg)
            frame = decoded.frame if decoded is not None and decoded.ok else None
            if not isinstance(frame, GatewayCorrection) or (
                lock_step and frame.sync_cycle not in recent
            ):
                foreign.append(i)  # no answer to the syncs of now: not this gateway's first
                continue
            try:
                freshness = recover_freshness(authenticator, data)
            except LogError:
                failed += 1
                if failed >= tries:
                    raise
                foreign.append(i)
                continue
            receiver = SecOCReceiver(authenticator, freshness - 1)
        if receiver.verify(data) is not VerifyStatus.OK:
            foreign.append(i)
    gone = set(foreign)
    return [m for i, m in enumerate(frames) if i not in gone], foreign


def gateway_restarts(frames: list[can.Message], codec: Codec) -> set[int]:
    """Where in the log a gateway may have come back: a GatewayStatus saying OFF with a
    GatewayCorrection after it (a gateway's last words come last; a restarted one says OFF
    in its hellos until its first SimSync)."""
    status_id, correction_id = codec.frame_id(GatewayStatus), codec.frame_id(GatewayCorrection)
    last_correction = max(
        (i for i, m in enumerate(frames) if m.arbitration_id == correction_id), default=-1
    )
    return {
        i
        for i, msg in enumerate(frames[:last_correction])
        if is_one_of(msg, (status_id,)) and says_off(msg, codec)
    }


def says_off(msg: can.Message, codec: Codec) -> bool:
    """Whether a GatewayStatus says OFF: a gateway's hello before its first SimSync, or its
    last words; never the status of a cycle it ran."""
    decoded = codec.decode(msg)
    frame = decoded.frame if decoded is not None and decoded.ok else None
    return isinstance(frame, GatewayStatus) and frame.mode is GatewayMode.OFF


def is_one_of(msg: can.Message, ids: tuple[int, ...]) -> bool:
    return not msg.is_extended_id and msg.arbitration_id in ids


def foreign_note(count: int, where: str) -> str:
    """The one line that says ``count`` corrections were left out, and of what (``where``)."""
    return (
        f"{count} GatewayCorrection frames not the gateway's (refused by SecOC: forged, or sent "
        f"again): left out{where}"
    )
