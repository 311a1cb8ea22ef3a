"""The harness of :mod:`tests.bus_scenarios` on a real SocketCAN ``vcan0``.

The functions ``tests/test_bus_loop.py`` runs on python-can's ``virtual`` bus and through a
remote hub run here on the kernel's CAN stack: every node bus is a ``socketcan`` socket on
``vcan0`` with the node's receive IDs as *kernel* filters (:func:`busnode.bus.open_bus`), and
the frame log is one more raw socket that receives everything; both nodes are threads of this
process. The autouse fixture of ``tests/conftest.py`` fails a test that leaves a bus open, here
too.

Fig. 10 bit for bit against the offline loop is not rerun here: ``test_hil_nodes.py`` checks
it, and fig9, with the nodes as the two processes ``rda run`` starts, recorded by candump
(the in-process run on ``vcan0`` repeated that check, at ~50 s of the guest's time).
"""

from __future__ import annotations

from collections.abc import Sequence

import can
import pytest

from busnode.bus import open_bus
from tests.bus_scenarios import BusFactory, check_lockstep_complete, run_lockstep


@pytest.fixture
def vcan_factory(vcan_channel: str) -> BusFactory:
    """New SocketCAN buses on ``vcan0``, filtered in the kernel to the IDs given."""
    kwargs = {"interface": "socketcan", "channel": vcan_channel}

    def factory(receive_ids: Sequence[int] | None) -> can.BusABC:
        return open_bus(kwargs, receive_ids=receive_ids)

    return factory


@pytest.mark.hil_run("bus")
def test_method_none_on_vcan0_never_corrects(vcan_factory: BusFactory) -> None:
    """fig9 for 4 s with ``--method none``: the lock step completes (400 cycles, no timeout)
    and every correction is exactly 0.0, the gateway arming (INIT, STANDBY) and then ACTIVE, as
    on the virtual bus."""
    run = run_lockstep(vcan_factory, "fig9", "none", duration_s=4.0)
    check_lockstep_complete(run, 400)
    assert (run.correction_rad == 0.0).all()
    modes = run.gateway["mode_cycles"]
    assert modes["INIT"] + modes["STANDBY"] + modes["ACTIVE"] == 400  # never a fault
    assert modes["ACTIVE"] > 300
