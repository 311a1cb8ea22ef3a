"""The HIL tier's runner (:mod:`tools.hil.cli`) and its VM provisioner (:mod:`tools.hil.vm`).

Run it from a checkout: ``make hil``, ``python -m tools.hil``, or ``rda hil``.
"""
