"""The controller ``G_C`` as the gateway runs it: a bank of discrete LTI controllers,
one per speed band, loaded from the packaged JSON (no python-control or slycot needed).

Each band's controller maps ``e = y_d - y_la`` [m] to ``delta_C`` [rad] (eq. 13).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rda_base.errors import ControllerFileError

FloatArray = NDArray[np.float64]

#: the packaged default controller bank
DEFAULT_BANK = "controller_bank.json"
#: packaged banks by name (``--controller NAME``): the default, and the one it replaced
PACKAGED_BANKS = {
    "leadlag": DEFAULT_BANK,
    "hinf-2026": "controller_bank_hinf2026.json",
}


@dataclass(frozen=True)
class StateSpaceMatrices:
    A: FloatArray
    B: FloatArray
    C: FloatArray
    D: FloatArray

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> StateSpaceMatrices:
        mats = [np.atleast_2d(np.asarray(obj[k], dtype=float)) for k in "ABCD"]
        n = mats[0].shape[0]
        if n == 0:
            mats[0] = np.zeros((0, 0))
            mats[1] = np.zeros((0, 1))
            mats[2] = np.zeros((1, 0))
        return cls(*mats)

    def to_json(self) -> dict[str, list[list[float]]]:
        return {k: np.asarray(getattr(self, k)).tolist() for k in "ABCD"}


@dataclass(frozen=True)
class BandController:
    """The controller used for speeds in ``[u_lo_mps, u_hi_mps]``."""

    u_lo_mps: float
    u_hi_mps: float
    u_design_mps: float
    continuous: StateSpaceMatrices
    discrete: StateSpaceMatrices
    dt_s: float
    gamma: float

    @property
    def order(self) -> int:
        return int(self.discrete.A.shape[0])


@dataclass(frozen=True)
class ControllerBank:
    """Controllers scheduled on the measured speed. A bank of one band is unscheduled."""

    variant: str
    dt_s: float
    bands: tuple[BandController, ...]
    meta: dict[str, Any]

    @property
    def edges_mps(self) -> FloatArray:
        """Upper band edges; band ``i`` is ``searchsorted(edges[:-1], u, 'right')``."""
        return np.array([b.u_hi_mps for b in self.bands])

    def band_index(self, speed_mps: float | FloatArray) -> Any:
        """Index of the band that covers ``speed_mps`` (clamped to the first/last band)."""
        return np.searchsorted(self.edges_mps[:-1], speed_mps, side="right")


def band_from_export(obj: dict[str, Any]) -> BandController:
    """One band from the ``rda design --export`` JSON format."""
    disc = obj["discrete"]
    return BandController(
        u_lo_mps=float(obj["speed_band_mps"][0]),
        u_hi_mps=float(obj["speed_band_mps"][1]),
        u_design_mps=float(obj["design_speed_mps"]),
        continuous=StateSpaceMatrices.from_json(obj["continuous"]),
        discrete=StateSpaceMatrices.from_json(disc),
        dt_s=float(disc["dt"]),
        gamma=float(obj["gamma"]),
    )


def _band_problem(band: BandController) -> str | None:
    """What makes a loaded band unusable, or None: the discrete controller's shapes (one
    input, ``e``; one output, ``delta_C``), a value that is not finite, a sample time or a
    speed band that is not one."""
    d = band.discrete
    n = d.A.shape[0]
    shapes = {"A": (n, n), "B": (n, 1), "C": (1, n), "D": (1, 1)}
    for name, shape in shapes.items():
        got = getattr(d, name).shape
        if got != shape:
            return f"expected discrete {name} of shape {shape} (order {n}), but got {got}"
        if not np.isfinite(getattr(d, name)).all():
            return f"discrete {name} holds a value that is not finite"
    if not (band.dt_s > 0 and np.isfinite(band.dt_s)):
        return f"expected a sample time dt > 0 s, but got {band.dt_s:g}"
    if not (0 <= band.u_lo_mps < band.u_hi_mps and np.isfinite(band.u_hi_mps)):
        return (
            f"expected a speed band 0 <= low < high, but got [{band.u_lo_mps:g}, "
            f"{band.u_hi_mps:g}] m/s"
        )
    return None


def load_bank(path: str | Path | None = None) -> ControllerBank:
    """Load a controller bank (the packaged default when ``path`` is None, a packaged bank when
    ``path`` is one of :data:`PACKAGED_BANKS`' names).

    The file holds ``{"variant", "sample_time_s", "bands": [<export objects>], ...}``. A single
    ``rda design --export`` file is also accepted, as a bank of one band.
    """
    try:
        if path is None or str(path) in PACKAGED_BANKS:
            name = PACKAGED_BANKS[str(path)] if path is not None else DEFAULT_BANK
            text = resources.files("gateway").joinpath("data", name).read_text()
            where = f"packaged {name}"
        else:
            text = Path(path).read_text()
            where = str(path)
        obj = json.loads(text)
        if not isinstance(obj, dict):
            raise TypeError(f"expected a JSON object, got {type(obj).__name__}")
        bands_json = obj.get("bands", [obj])
        if not isinstance(bands_json, list) or not bands_json:
            raise ValueError("expected 'bands': a list of at least one band")
        bands = tuple(band_from_export(b) for b in bands_json)
    except FileNotFoundError as exc:
        raise ControllerFileError(f"controller file {exc.filename or path} does not exist") from exc
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ControllerFileError(
            f"controller file {path or DEFAULT_BANK} is not a valid controller JSON: {exc!r}"
        ) from exc
    for i, band in enumerate(bands):
        problem = _band_problem(band)
        if problem:
            raise ControllerFileError(f"controller file {where}: band {i}: {problem}")
    for i in range(1, len(bands)):
        if not bands[i].u_lo_mps >= bands[i - 1].u_hi_mps - 1e-9:
            raise ControllerFileError(
                f"controller file {where}: expected speed bands in increasing order without "
                f"overlap, but band {i} starts at {bands[i].u_lo_mps:g} m/s, below band "
                f"{i - 1}'s end {bands[i - 1].u_hi_mps:g} m/s"
            )
    dts = {b.dt_s for b in bands}
    if len(dts) != 1:
        raise ControllerFileError(
            f"controller file {where}: bands have different sample times {dts}"
        )
    return ControllerBank(
        variant=str(obj.get("variant", "export")),
        dt_s=bands[0].dt_s,
        bands=bands,
        meta={k: v for k, v in obj.items() if k != "bands"},
    )
