"""Vehicle parameters: Table 1 of Alirezaei et al. (IFAC 2011).

One frozen dataclass holds a parameter set; :data:`NOMINAL` is Table 1's nominal column and
:data:`TABLE1_RANGES` its uncertainty column. Units are SI throughout.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass

from rda_base.errors import ParameterError


@dataclass(frozen=True)
class VehicleParams:
    """Bicycle-model parameters (Table 1)."""

    m: float = 1300.0  #: vehicle mass [kg]
    Iz: float = 3000.0  #: yaw moment of inertia [kg m^2]
    Cf: float = 100_000.0  #: front axle cornering stiffness [N/rad]
    Cr: float = 160_000.0  #: rear axle cornering stiffness [N/rad]
    a: float = 1.0  #: CG to front axle [m]
    b: float = 1.5  #: CG to rear axle [m]
    u: float = 25.0  #: longitudinal speed [m/s]
    x_la: float = 45.0  #: camera look-ahead distance ahead of the CG [m]

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            lo, hi = PHYSICAL_LIMITS[f.name]
            if not (lo < value <= hi):
                raise ParameterError(
                    f"vehicle parameter {f.name}={value!r} is not physical; "
                    f"expected {lo} < {f.name} <= {hi}"
                )

    @property
    def l(self) -> float:  # noqa: E743 - the paper's wheelbase symbol
        """Wheelbase a + b [m]."""
        return self.a + self.b

    def replace(self, **changes: float) -> VehicleParams:
        """A copy with some parameters changed."""
        return dataclasses.replace(self, **changes)

    def with_overrides(self, overrides: Mapping[str, float]) -> VehicleParams:
        """A copy with ``NAME=VALUE`` overrides, naming any unknown parameter clearly."""
        known = {f.name for f in dataclasses.fields(self)}
        for name in overrides:
            if name not in known:
                names = ", ".join(sorted(known))
                raise ParameterError(
                    f"unknown vehicle parameter {name!r}; expected one of: {names}"
                )
        return dataclasses.replace(self, **overrides)


#: Open lower / closed upper bounds a value must sit in to be physical at all.
PHYSICAL_LIMITS: dict[str, tuple[float, float]] = {
    "m": (0.0, 1e5),
    "Iz": (0.0, 1e6),
    "Cf": (0.0, 1e7),
    "Cr": (0.0, 1e7),
    "a": (0.0, 10.0),
    "b": (0.0, 10.0),
    "u": (0.0, 100.0),
    "x_la": (0.0, 200.0),
}

NOMINAL = VehicleParams()

#: Table 1's uncertainty ranges (min, max). a, b and x_la are fixed.
TABLE1_RANGES: dict[str, tuple[float, float]] = {
    "m": (1100.0, 1500.0),
    "Iz": (2550.0, 3450.0),
    "Cf": (50_000.0, 100_000.0),
    "Cr": (80_000.0, 160_000.0),
    "u": (15.0, 35.0),
}

#: The speeds the certification checks run at [m/s].
CHECK_SPEEDS_MPS: tuple[float, ...] = (15.0, 25.0, 35.0)


def table1_corners(
    speeds_mps: tuple[float, ...] = CHECK_SPEEDS_MPS, base: VehicleParams = NOMINAL
) -> Iterator[VehicleParams]:
    """Every corner of Table 1's (m, Iz, Cf, Cr) box, at each of ``speeds_mps``."""
    names = ("m", "Iz", "Cf", "Cr")
    for u in speeds_mps:
        for values in itertools.product(*(TABLE1_RANGES[n] for n in names)):
            yield base.replace(u=u, **dict(zip(names, values, strict=True)))


def table1_grid(
    points: int, speeds_mps: tuple[float, ...] = CHECK_SPEEDS_MPS, base: VehicleParams = NOMINAL
) -> Iterator[VehicleParams]:
    """A regular grid of ``points`` values per parameter over Table 1's box, at each speed."""
    import numpy as np

    names = ("m", "Iz", "Cf", "Cr")
    axes = [np.linspace(*TABLE1_RANGES[n], points) for n in names]
    for u in speeds_mps:
        for values in itertools.product(*axes):
            yield base.replace(u=u, **{n: float(v) for n, v in zip(names, values, strict=True)})


def parse_overrides(items: Sequence[str]) -> dict[str, float]:
    """``["m=1400", "u=30"]`` -> ``{"m": 1400.0, "u": 30.0}``: the ``--param`` syntax.

    Raises
    ------
    ParameterError
        An item that is not ``NAME=VALUE`` with a finite number.
    """
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ParameterError(f"--param expects NAME=VALUE (e.g. Cf=60000), got {item!r}")
        try:
            value = float(text)
        except ValueError:
            raise ParameterError(
                f"--param {name}: expected a number in NAME=VALUE, got {text!r}"
            ) from None
        if not math.isfinite(value):
            raise ParameterError(f"--param {name}: expected a finite number, got {text!r}")
        out[name] = value
    return out


def params_with_overrides(items: Sequence[str], base: VehicleParams | None = None) -> VehicleParams:
    """The nominal car (or ``base``) with ``--param NAME=VALUE`` items applied."""
    return (base or NOMINAL).with_overrides(parse_overrides(items))
