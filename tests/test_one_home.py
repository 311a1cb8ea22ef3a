"""Facts with one definition each: the places that use them agree with it."""

from __future__ import annotations

import argparse

from dbc.codec import Codec, GatewayCorrection
from dbc.lockstep import SYNC_CYCLE_MODULO, AnswerPairing, answers, wire_cycle
from gateway.control_law import LawConfig, Method
from gateway.controller import load_bank
from rda.cli import build_parser
from timing import GATEWAY_PERIOD_S
from vehicle_model.highway import HIGHWAY


def test_the_period_is_the_dbc_cycle_time_and_the_bank_sample_time() -> None:
    assert Codec.default().cycle_time_s(GatewayCorrection) == GATEWAY_PERIOD_S
    assert load_bank().dt_s == GATEWAY_PERIOD_S


def test_the_sync_cycle_wrap_is_the_width_of_its_signal() -> None:
    signal = Codec.default().database.get_message_by_name("GatewayCorrection").get_signal_by_name(
        "GWC_SyncCycle"
    )
    assert 2**signal.length == SYNC_CYCLE_MODULO
    assert wire_cycle(257) == 1 and answers(1, 257) and not answers(1, 256)


def test_the_law_uses_the_highway_safe_limit() -> None:
    assert LawConfig().y_L_m == HIGHWAY.safe_limit_m


def _choices(command: str) -> list[str]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    action = next(a for a in sub.choices[command]._actions if "--method" in a.option_strings)
    return list(action.choices or [])


def test_every_method_option_lists_the_enum() -> None:
    names = [m.value for m in Method]
    for command in ("simulate", "run", "replay", "gateway"):
        assert _choices(command) == names, command


def test_the_first_correction_after_a_sync_answers_it() -> None:
    pairing = AnswerPairing()
    assert pairing.on_correction() is None  # before any SimSync: a hello-phase frame
    pairing.on_sync(7)
    assert pairing.awaiting
    assert pairing.on_correction() == 7
    assert pairing.on_correction() is None  # the last words, or a second answer
    pairing.on_sync(8)
    assert pairing.on_correction() == 8
