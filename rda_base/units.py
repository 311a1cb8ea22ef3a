"""Unit conversions, one definition each (opendbc's ``conversions.py`` habit).

The code works in SI units and radians throughout; degrees appear only at the edges (the
command line, plots, DBC signals), multiplied or divided by these.
"""

from __future__ import annotations

import math
from typing import Final

#: radians per degree: ``angle_rad = angle_deg * RAD_PER_DEG``
RAD_PER_DEG: Final = math.pi / 180.0
#: degrees per radian: ``angle_deg = angle_rad * DEG_PER_RAD``
DEG_PER_RAD: Final = 180.0 / math.pi
