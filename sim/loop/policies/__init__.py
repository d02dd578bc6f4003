"""Every ego policy of the closed loop, one module per family, behind the policy seam
(sim/loop/policy.py: `Policy.reset`, `Policy.act`).

- registry.py: every policy's name and description, the one place they are defined; builds a
  policy by name (`build_policy`) and parses the CLI's --policy lists. A new policy is one
  `@register_policy(name, description)` builder there.
- rule_based.py: `idm`, highway-env's own IDM/MOBIL ego.
- planner_based.py: the CasADi planner on a forecaster's predictions (pioformer-, ctn-, cv-,
  static-planner, pioformer-planner-dipp).
- oracle.py: the planner on privileged forecasts (`oracle-planner`).
- pdm_closed/: PDM-Closed (`pdm-closed`, `pdm-closed-pioformer`), laid out as tuplan_garage lays it
  out: centre line, forecasts, proposals, scorer, the policy.
- predictors.py: the forecasters the planner-based policies plan on, built by kind.
- closed_loop_config.py: the planner configuration of the closed loop.

Importing the package or the registry loads neither torch, CasADi nor highway-env: heavy parts
are built by `build_policy`.
"""
