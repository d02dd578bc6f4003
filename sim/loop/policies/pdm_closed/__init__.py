"""PDM-Closed (Dauner et al., CoRL 2023, "Parting with Misconceptions about Learning-based Vehicle
Motion Planning"), nuPlan's rule-based anchor, as tuplan_garage publishes it, on our scenes; laid
out as tuplan_garage lays it out:

- config.py: the published set-up (paths, target speeds, horizon, IDM, LQR tracker, lags,
  emergency brake, drivable tolerance, perception);
- centre_line.py: the centre line the proposals follow (PDM's path), its kinks rounded;
- forecast.py: the other agents' forecasts over PDM's horizon (PDM's observation);
- proposals.py: IDM references along each path, tracked by nuPlan's LQR tracker on nuPlan's
  lagged bicycle (motion/lqr_tracker.py, motion/bicycle.py);
- ego_areas.py: where each simulated box lies on the lanes (several lanes, off-road, off-route,
  intersection);
- scorer.py: the published closed-loop terms of each proposal (the rules of sim/rules/) and the choice;
- emergency_brake.py: the brake when the best proposal meets an at-fault collision within 2 s;
- policy.py: the `pdm-closed` and `pdm-closed-pioformer` policies.
"""
