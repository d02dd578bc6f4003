"""CasADi least-squares planner (paper Sec. 4.6, eq. 34).

    from planner import Planner, PlannerConfig, PlanningInput, Plan
    planner = Planner(PlannerConfig())        # builds the CasADi Functions once
    plan = planner.plan(inp)                  # warm-starts from this key's previous plan
    plan = planner.plan(inp_left, warm_start_key="left")   # another reference line
    planner.reset()                           # new episode

No import of sim, highway-env or torch here: inputs are plain numpy arrays.
"""
from .config import CostWeights, PlannerConfig, SafetyMargins, SolverSettings
from .planner import Plan, Planner
from .planning_input import PlanningInput
from .problem import ProblemInstance, residual_jacobian, residual_vector, total_cost

__all__ = ["CostWeights", "Plan", "Planner", "PlannerConfig", "PlanningInput", "SafetyMargins",
           "SolverSettings", "ProblemInstance", "residual_jacobian", "residual_vector", "total_cost"]
