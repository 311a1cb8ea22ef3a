"""The wire contract both CAN nodes share.

* ``rda.dbc``: the frames, their signals, cycle times and E2E Data IDs;
* :mod:`dbc.frames`: the frames as SI-unit dataclasses;
* :mod:`dbc.codec`: the one codec both nodes use (cantools + AUTOSAR E2E profile 2);
* :mod:`dbc.e2e`: the E2E CRC, alive counter and receiver check;
* :mod:`dbc.lockstep`: the lock-step protocol (``docs/protocol.md`` writes it out).
"""

from rda_base.compiled import install as _install_compiled

_install_compiled()  # before any module of the package: the mypyc build, if it is current
