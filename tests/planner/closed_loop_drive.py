"""Drive a scripted conflict situation in closed loop with the planner (behaviour tests' harness).

Each cycle: exact predictions of the scripted neighbours from now (all modes equal), plan with
the control applied last cycle, apply the plan's first control through the planner's bicycle
(planner/dynamics.py, equal to highway-env's: tests/planner/test_planner_model.py), advance the
script one step. Overlaps are judged by highway-env's own polygon test.
"""
from dataclasses import dataclass, field

import numpy as np
from highway_env.utils import are_polygons_intersecting, rect_corners

from planner.dynamics import rollout
from planner.random_inputs import VEHICLE_SIZE
from planner.reference import lane_reference


def polygon(centre, length, width, heading):
    corners = rect_corners(np.asarray(centre, float), length, width, heading)
    return np.vstack([corners, corners[:1]])


def boxes_intersect(c1, h1, size1, c2, h2, size2) -> bool:
    zero = np.zeros(2)
    return bool(are_polygons_intersecting(polygon(c1, *size1, h1), polygon(c2, *size2, h2), zero, zero)[0])


@dataclass
class Drive:
    states: list = field(default_factory=list)  #: driven ego states after each cycle [4]
    controls: list = field(default_factory=list)  #: applied controls [2]
    plans: list = field(default_factory=list)
    driven_overlap: list = field(default_factory=list)  #: (cycle, vehicle) where the driven boxes overlap
    plan_overlap: list = field(default_factory=list)  #: (cycle, step, vehicle) where a plan overlaps a prediction
    max_lateral: float = 0.0  #: largest |offset| of the driven ego from its lane centre [m]


def drive(planner, scenario, cycles: int) -> Drive:
    cfg = planner.config
    T, dt, K = cfg.horizon_steps, cfg.step_s, cfg.num_modes
    state = scenario.ego_state()
    previous = None
    planner.reset()
    out = Drive()
    line = scenario.lane.centre_line()
    for n in range(cycles):
        t_now = n * dt
        plan = planner.plan(scenario.planning_input(state, t_now, T, dt, K, previous))
        out.plans.append(plan)
        times = t_now + dt * np.arange(1, T + 1)
        for j, v in enumerate(scenario.vehicles):
            pos, head = v.pose(scenario.lane, times)
            for t in range(T):
                if boxes_intersect(plan.states[t, :2], plan.states[t, 2], VEHICLE_SIZE, pos[t], head[t], v.size):
                    out.plan_overlap.append((n, t, j))
                    break
        u = plan.controls[0].copy()
        state = rollout(state, u[None], dt, cfg.wheelbase)[0]
        previous = u
        out.states.append(state)
        out.controls.append(u)
        for j, v in enumerate(scenario.vehicles):
            pos, head = v.pose(scenario.lane, np.array([t_now + dt]))
            if boxes_intersect(state[:2], state[2], VEHICLE_SIZE, pos[0], head[0], v.size):
                out.driven_overlap.append((n, j))
    out.max_lateral = float(np.max(np.abs(lane_reference(line, np.array(out.states)[:, :2]).lateral)))
    return out
