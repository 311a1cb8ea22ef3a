"""The host side of the HIL tier: checks of the artefacts the guest's runs left.

Nothing here needs a bus, so the parent folder's vcan requirement and node zygote are
replaced by no-ops. ``rda hil`` runs this folder on the host once the guest is done, with
``RDA_HIL_ARTEFACTS`` naming the tier's out folder; without it the tests skip.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest


@pytest.fixture(scope="session", autouse=True)
def _node_zygote() -> Iterator[None]:
    """No node runs here: no zygote (overrides ``tests/hil/conftest.py``'s)."""
    yield None


@pytest.fixture(autouse=True)
def _needs_vcan() -> None:
    """These checks read files: no vcan needed (overrides ``tests/hil/conftest.py``'s)."""


@pytest.fixture(scope="session")
def artefacts() -> Path:
    """The tier's out folder (``RDA_HIL_ARTEFACTS``, set by ``rda hil`` for this phase)."""
    path = os.environ.get("RDA_HIL_ARTEFACTS")
    if not path:
        pytest.skip("checks of the HIL tier's artefacts: `rda hil` runs them after its runs")
    return Path(path)
