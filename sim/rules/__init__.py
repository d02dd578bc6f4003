"""nuPlan's closed-loop rules, defined once, as pure functions on arrays.

Used by PDM-Closed's scorer (sim/loop/policies/pdm_closed/scorer.py and ego_areas.py), which
applies them to its simulated proposals against forecasts, and by the episode metrics
(sim/evaluation/), which apply them to the logged episode:

- collisions.py: collision types, which of them the ego is at fault for, the collision energy,
  nuPlan's ahead / behind angles from the rear axle;
- ttc.py: time to collision under constant-velocity projection;
- drivable_area.py: whether the ego's box stays on the road's lanes and junction pavement;
- junctions.py: the lane graph, junctions' conflict areas and pavement from the lanes' centre
  lines, and nuPlan's test of a box within one lane or connected lanes;
- driving_direction.py: distance driven against the lane direction, and its score;
- speed_limit.py: speed-limit compliance;
- comfort.py: nuPlan's six filtered comfort checks.

This layer sits between sim.data and sim.loop: it reads no episode log (sim/evaluation does) and
no simulator state.
"""
