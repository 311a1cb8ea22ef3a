"""The gateway ECU: its inputs, mode machine, limits, control law and CAN node."""

from rda_base.compiled import install as _install_compiled

_install_compiled()  # before any module of the package: the mypyc build, if it is current
