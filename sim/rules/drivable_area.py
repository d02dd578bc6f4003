"""nuPlan's drivable-area compliance: every corner of the ego's box stays on the drivable area.

Our drivable area is the union of the lanes' strips (a lane's centre line widened by half its
width on either side) and the junctions' pavement (sim/rules/junctions.py: the convex hull of
the lanes meeting at a fork, merge or crossing, near it). A point lies `outside_lane_strip` by
its distance to the lane's centre line minus the half width; a box leaves the drivable area when
one of its corners lies farther than a tolerance outside every strip and pavement
(`off_drivable_area`).

The episode metrics allow nuPlan's 0.3 m (EVALUATION_TOLERANCE_M; nuplan-devkit's
`drivable_area_compliance` max_violation_threshold). nuPlan's map polygons include the pavement
between lanes at junctions; without the junction pavement, correct turns at the roundabout's
entries and exits reach 0.4 m outside the strips. They measure the distance to each lane's
centre line segment by segment (sim/evaluation/road_compliance.py). PDM-Closed checks its
proposals' corners against the lane strips (`outside_lane_strip`, segment by segment) and the
junction pavement with no tolerance, as published (sim/loop/policies/pdm_closed/ego_areas.py).
"""
from __future__ import annotations

import numpy as np

#: nuPlan's tolerance: a corner this far outside every lane strip and junction pavement leaves the
#: drivable area [m].
EVALUATION_TOLERANCE_M = 0.3


def outside_lane_strip(distance_m: np.ndarray, half_width_m: np.ndarray) -> np.ndarray:
    """How far [...] [m] points at `distance_m` [...] from a lane's centre line lie outside its strip
    of half width `half_width_m` (broadcast together; negative inside)."""
    return distance_m - half_width_m


def off_drivable_area(corner_outside_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Whether boxes leave the drivable area, from how far outside the nearest lane strip each of
    their corners lies, corner_outside_m [..., 4] -> [...] bool."""
    return (corner_outside_m > tolerance_m).any(axis=-1)
