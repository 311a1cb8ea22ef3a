"""Fixtures for every test."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import can
import pytest

#: tests that must run before any other test has started a thread that outlives it (a Dask
#: cluster leaves its "Dask-Offload" thread behind for good): a zygote forks only while the
#: process has one thread (rda.zygote)
RUN_FIRST = ("test_zygote.py",)


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    first = [item for item in items if item.path.name in RUN_FIRST]
    if first:
        items[:] = first + [item for item in items if item.path.name not in RUN_FIRST]


@pytest.fixture(autouse=True)
def no_bus_left_open(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Fail any test that leaves a CAN bus open (python-can's own test habit)."""
    from busnode.bus import shutdown_bus

    created: list[can.BusABC] = []
    original_init = can.BusABC.__init__

    def recording_init(self: can.BusABC, *args: Any, **kwargs: Any) -> None:
        original_init(self, *args, **kwargs)
        created.append(self)

    monkeypatch.setattr(can.BusABC, "__init__", recording_init)
    yield
    left_open = [bus for bus in created if not bus._is_shutdown]
    for bus in left_open:
        shutdown_bus(bus)
    if left_open:
        pytest.fail(f"the test left {len(left_open)} bus(es) open: {left_open}")
