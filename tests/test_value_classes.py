"""The dataclasses made every cycle have their ``__init__`` written out (``init=False``), so that
mypyc compiles it (:mod:`dbc.frames` says why). Written out, it can drift from the fields: these
tests hold every such ``__init__`` to what ``dataclasses`` would have generated.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect

import pytest

from rda_base.compiled import MODULES
from tests.test_compiled import fresh

#: the classes made on the hot path (``rda bench``'s cycle and lock step); each must be found
HOT: frozenset[str] = frozenset(
    {
        "dbc.codec.Decoded",
        *(
            f"dbc.frames.{name}"
            for name in (
                "SteeringAngle",
                "CameraLane",
                "VehicleSpeed",
                "ActuatorStatus",
                "GatewayCorrection",
                "GatewayStatus",
                "SimSync",
                "SimTruth",
            )
        ),
        "gateway.modes.ModeInputs",
        "gateway.modes.ModeState",
        "gateway.modes.ModeOutput",
        "gateway.modes._Cycle",
        "gateway.ecu.CycleOutput",
        "vehicle_sim.actuator.ActuatorOutput",
        "vehicle_sim.simulator.Measurements",
    }
)


def written_out() -> dict[str, type]:
    """Every dataclass of the compiled modules whose own ``__init__`` is not the generated one."""
    found: dict[str, type] = {}
    for module_name in MODULES:
        module = importlib.import_module(module_name)
        for name, obj in vars(module).items():
            if (
                isinstance(obj, type)
                and obj.__module__ == module_name
                and dataclasses.is_dataclass(obj)
                and not obj.__dataclass_params__.init  # type: ignore[attr-defined]
            ):
                found[f"{module_name}.{name}"] = obj
    return found


def check(cls: type) -> None:
    """``cls(...)`` takes the fields in order, with their defaults, and stores each in its own."""
    fields = [f for f in dataclasses.fields(cls) if f.init]
    params = list(inspect.signature(cls).parameters.values())
    assert [p.name for p in params] == [f.name for f in fields], cls
    for p, f in zip(params, fields, strict=True):
        assert p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD, (cls, p)
        assert f.default_factory is dataclasses.MISSING, (cls, f.name)  # not written out here
        expected = inspect.Parameter.empty if f.default is dataclasses.MISSING else f.default
        assert p.default == expected and type(p.default) is type(expected), (cls, f.name)
    marks = [object() for _ in fields]
    for obj in (cls(*marks), cls(**{f.name: m for f, m in zip(fields, marks, strict=True)})):
        assert [getattr(obj, f.name) for f in fields] == marks, cls
    defaulted = cls(*marks[: sum(p.default is inspect.Parameter.empty for p in params)])
    for p in params:
        if p.default is not inspect.Parameter.empty:
            assert getattr(defaulted, p.name) == p.default, (cls, p.name)
    if cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(cls(*marks), fields[0].name, marks[-1])


def test_every_hot_class_has_its_init_written_out() -> None:
    assert set(written_out()) >= HOT


def test_a_written_out_init_is_the_one_dataclasses_would_generate() -> None:
    """In the sources, in a fresh interpreter: a compiled ``__init__`` checks its arguments'
    types, so the marks cannot go in, and mypyc's ``__text_signature__`` marks every parameter
    positional-only although keywords work. The build is of these very sources
    (:mod:`rda_base.compiled`), and ``tests/test_compiled.py`` holds it to their answers."""
    code = (
        "from tests.test_value_classes import check, written_out\n"
        "from rda_base import compiled\n"
        "assert compiled.STATUS != 'compiled', compiled.STATUS\n"
        "for name, cls in sorted(written_out().items()):\n"
        "    check(cls)\n"
        "    print(name)\n"
    )
    assert set(fresh(code, compiled_env="0").split()) >= HOT


def test_the_frames_keep_what_users_rely_on() -> None:
    from dbc.frames import CameraLane, GatewayCorrection

    lane = CameraLane(1.0, 20.0)
    assert lane == CameraLane(1.0, 20.0, 3, True, 0.0) and hash(lane) == hash(CameraLane(1.0, 20))
    assert dataclasses.replace(lane, valid=False) == CameraLane(1.0, 20.0, valid=False)
    assert dataclasses.asdict(lane)["look_ahead_m"] == 20.0
    assert repr(lane) == (
        "CameraLane(y_la_m=1.0, look_ahead_m=20.0, quality=3, valid=True, age_s=0.0)"
    )
    assert GatewayCorrection(0.1, True, 7) == GatewayCorrection(0.1, True, 8)  # compare=False
