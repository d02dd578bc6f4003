"""PDM-Closed (Dauner et al., CoRL 2023, "Parting with Misconceptions about Learning-based Vehicle
Motion Planning"), nuPlan's rule-based anchor, on our scenes; laid out as tuplan_garage lays it out:

- config.py: the proposals' set-up (offsets, speeds, horizon, IDM, tracker, perception);
- centre_line.py: the centre line the proposals follow (PDM's path);
- forecast.py: the other agents' forecasts over PDM's horizon (PDM's observation);
- proposals.py: the proposals, each simulated with IDM and pure pursuit on the kinematic bicycle;
- scorer.py: nuPlan's closed-loop terms of each proposal (the rules of sim/rules/) and the choice;
- policy.py: the `pdm-closed` and `pdm-closed-pioformer` policies.
"""
