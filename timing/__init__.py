"""Timing both nodes share: the gateway period, clocks and the fixed-rate loop.

:data:`GATEWAY_PERIOD_S` is the one definition of the control period. The DBC's cycle time
of GatewayCorrection and the controller bank's sample time must agree with it (the codec and
the bank loader are checked against it by tests).
"""

from typing import Final

from rda_base.compiled import install as _install_compiled

_install_compiled()  # before any module of the package: the mypyc build, if it is current

#: the gateway's control period [s]: 100 Hz
GATEWAY_PERIOD_S: Final = 0.01
