"""The vehicle simulator: the plant, driver, sensors, actuator and its CAN node."""

from rda_base.compiled import install as _install_compiled

_install_compiled()  # before any module of the package: the mypyc build, if it is current
