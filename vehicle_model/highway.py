"""The highway's cross-section: the one place the safe limit ``y_L`` and the road border are set.

The lateral coordinate ``y`` is measured from the centre of a two-lane highway carriageway
(positive left). Values follow common European motorway practice:

* two lanes of 3.75 m: the carriageway edge lines are at +-3.75 m. The safe limit ``y_L``
  is placed there: the look-ahead point should stay on the carriageway;
* a 2.5 m paved hard shoulder beyond each edge line: the pavement ends at +-6.25 m;
* a car of 1.8 m width: its CG is 0.9 m from its side, so a wheel leaves the pavement when
  ``|y_cg| > 6.25 - 0.9 = 5.35 m``. That is the ``road_border_m`` a run must not pass.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class HighwayGeometry:
    lane_width_m: float = 3.75
    lanes: int = 2
    shoulder_width_m: float = 2.5
    vehicle_half_width_m: float = 0.9

    @property
    def safe_limit_m(self) -> float:
        """``y_L``: half the carriageway width [m]."""
        return 0.5 * self.lanes * self.lane_width_m

    @property
    def road_border_m(self) -> float:
        """Largest ``|y_cg|`` with all wheels on the pavement [m]."""
        return self.safe_limit_m + self.shoulder_width_m - self.vehicle_half_width_m

    def lane_centre_m(self, lane: int) -> float:
        """Centre of lane ``lane`` (0 = rightmost) [m]."""
        return -self.safe_limit_m + (lane + 0.5) * self.lane_width_m


HIGHWAY = HighwayGeometry()
