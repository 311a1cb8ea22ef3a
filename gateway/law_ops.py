"""The few operations the control law needs beyond ``+ - * /``, for one vehicle or for many.

:class:`gateway.control_law.ControlLaw` writes its equations once, with Python's arithmetic
operators, on values that are either plain floats (one vehicle: the gateway and the offline
loop) or numpy arrays of ``N`` vehicles (the batch simulator). Both evaluate the same IEEE
operations in the same order, so vehicle ``i`` of a batch is bit for bit the single run.

What operators cannot say the same way for both (a saturation, a choice per vehicle, a lookup
in a ring of past samples, "any vehicle?") is here, as :data:`ONE` (floats, the builtins) and
:data:`MANY` (numpy). Plain floats are what makes one vehicle fast: a numpy call on a
one-element array costs ~0.5 us, a float operation ~20 ns.
"""

from __future__ import annotations

import bisect
from typing import Any, Protocol

import numpy as np

__all__ = ["MANY", "ONE", "LawOps"]


class LawOps(Protocol):
    """What :class:`gateway.control_law.ControlLaw` asks of its values."""

    def value(self, v: Any, n: int) -> Any:
        """An input as the law's value type (a float, or an array of ``n``)."""

    def full(self, fill: float | bool, n: int) -> Any:
        """``fill`` for every vehicle (a bool gives a mask)."""

    def sat(self, v: Any, limit: float) -> Any:
        """``v`` saturated to ``[-limit, limit]``: ``eta v + lambda`` of eqs. (14), (16)."""

    def select(self, where: Any, a: Any, b: Any) -> Any:
        """``a`` where ``where``, else ``b``."""

    def any(self, v: Any) -> bool:
        """Is ``v`` non-zero (True) for any vehicle?"""

    def differs(self, a: Any, b: Any) -> Any:
        """``a != b`` per vehicle (NaN differs from everything)."""

    def band_of(self, edges: Any, speed: Any) -> Any:
        """The band index of each speed: ``searchsorted(edges, speed, 'right')``."""

    def at_rest(self, state: list[Any]) -> Any:
        """True per vehicle whose every state is exactly zero."""

    def lag(self, age: Any, inv_dt: float, most: int) -> Any:
        """``round(age / dt)`` samples, within ``[0, most]`` (NaN: 0)."""

    def ring(self, depth: int, n: int) -> Any:
        """A ring of ``depth`` past samples, all zero."""

    def ring_read(self, ring: Any, index: Any) -> Any:
        """Each vehicle's sample at its ``index`` in the ring."""

    def ring_fill(self, ring: Any, where: Any, v: Any) -> Any:
        """The ring with every sample set to ``v`` where ``where`` (the ring, or a new one)."""

    def divide_or_zero(self, a: Any, b: Any) -> Any:
        """``a / b``, and 0 where ``b`` is 0."""


class _One:
    """One vehicle: floats and the builtins."""

    def value(self, v: Any, n: int) -> float:
        return float(v)

    def full(self, fill: float | bool, n: int) -> float | bool:
        return fill

    def sat(self, v: float, limit: float) -> float:
        # max/min keep their first argument on a tie or NaN, as np.maximum/np.minimum do here
        return min(max(v, -limit), limit)

    def select(self, where: Any, a: Any, b: Any) -> Any:
        return a if where else b

    def any(self, v: Any) -> bool:
        return bool(v)

    def differs(self, a: Any, b: Any) -> bool:
        return bool(a != b)

    def band_of(self, edges: Any, speed: float) -> int:
        return bisect.bisect_right(edges, speed)

    def at_rest(self, state: list[float]) -> bool:
        return not any(state)

    def lag(self, age: float, inv_dt: float, most: int) -> int:
        # max(0.0, nan) is 0.0; round() is round-half-even, as np.rint
        return round(min(float(most), max(0.0, age * inv_dt)))

    def ring(self, depth: int, n: int) -> list[float]:
        return [0.0] * depth

    def ring_read(self, ring: list[float], index: int) -> float:
        return ring[index]

    def ring_fill(self, ring: list[float], where: Any, v: float) -> list[float]:
        return [v] * len(ring) if where else ring

    def divide_or_zero(self, a: float, b: float) -> float:
        return a / b if b != 0.0 else 0.0


class _Many:
    """``N`` vehicles: numpy arrays of shape ``(N,)``; a ring is ``(depth, N)``."""

    def value(self, v: Any, n: int) -> Any:
        # always a copy: the law keeps some inputs as its outputs (y_la as the estimate of
        # ``indirect``), and a caller may write into those after the step
        return np.array(np.broadcast_to(np.asarray(v, dtype=np.float64), (n,)))

    def full(self, fill: float | bool, n: int) -> Any:
        return np.full(n, fill)

    def sat(self, v: np.ndarray, limit: float) -> Any:
        # np.minimum/np.maximum are np.clip without its Python wrapper, the same values
        return np.minimum(np.maximum(v, -limit), limit)

    def select(self, where: Any, a: Any, b: Any) -> Any:
        return np.where(where, a, b)

    def any(self, v: Any) -> bool:
        return bool(np.any(v))

    def differs(self, a: Any, b: Any) -> Any:
        return np.not_equal(a, b)

    def band_of(self, edges: Any, speed: np.ndarray) -> Any:
        return np.searchsorted(edges, speed, side="right")

    def at_rest(self, state: list[np.ndarray]) -> Any:
        rest = np.ones(state[0].shape if state else (), dtype=bool)
        for s in state:
            rest &= s == 0.0
        return rest

    def lag(self, age: np.ndarray, inv_dt: float, most: int) -> Any:
        lag = np.rint(np.fmin(float(most), np.fmax(0.0, age * inv_dt)))  # fmax: NaN -> 0
        return lag.astype(np.intp)

    def ring(self, depth: int, n: int) -> Any:
        return np.zeros((depth, n))

    def ring_read(self, ring: np.ndarray, index: np.ndarray) -> Any:
        return ring[index, np.arange(ring.shape[1])]

    def ring_fill(self, ring: np.ndarray, where: Any, v: np.ndarray) -> Any:
        ring[:, where] = v[where]
        return ring

    def divide_or_zero(self, a: np.ndarray, b: np.ndarray) -> Any:
        out = np.zeros(np.broadcast(a, b).shape)
        np.divide(a, b, out=out, where=b != 0.0)
        return out


#: the operations for one vehicle (floats) and for many (numpy arrays)
ONE: LawOps = _One()
MANY: LawOps = _Many()
