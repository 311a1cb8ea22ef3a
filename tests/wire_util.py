"""What tests need to know of the wire: the correction's resolution, and genuine (SecOC-signed)
corrections for feeding a vehicle node by hand."""

from __future__ import annotations

from collections.abc import Iterable

import can

from dbc.codec import Codec, GatewayCorrection
from dbc.secoc import AUTHENTIC_LENGTH, DEVELOPMENT_KEY, Authenticator, SecOCSender
from rda_base.units import RAD_PER_DEG

_SIGNAL = (
    Codec.default()
    .database.get_message_by_name("GatewayCorrection")
    .get_signal_by_name("GWC_CorrectionAngle")
)
#: half the resolution of GWC_CorrectionAngle, in radians (what the wire rounds a command by)
CORRECTION_HALF_LSB_RAD = 0.5 * float(_SIGNAL.scale) * RAD_PER_DEG


class Signer:
    """Signs GatewayCorrection frames as a genuine gateway would, freshness 0, 1, 2, ...

    The tests run with the development key (no RDA_SECOC_KEY in their environment)."""

    def __init__(self, freshness: int = 0) -> None:
        self.sender = SecOCSender(Authenticator(DEVELOPMENT_KEY), freshness)

    def sign(self, msg: can.Message) -> can.Message:
        return can.Message(
            arbitration_id=msg.arbitration_id,
            is_extended_id=False,
            dlc=8,
            data=self.sender.secure(msg.data[:AUTHENTIC_LENGTH]),
        )

    def all(self, msgs: Iterable[can.Message]) -> list[can.Message]:
        return [self.sign(m) for m in msgs]


def genuine(codec: Codec, frame: GatewayCorrection, counter: int, signer: Signer) -> can.Message:
    """``frame`` encoded with ``counter`` and signed by ``signer``."""
    return signer.sign(codec.encode(frame, counter))
