"""The starts of the solver: the initial plans each step's solves begin from.

"initial": inverse kinematics of the ego's top-mode prediction, as the paper does; "warm": the
previous plan shifted one step; "car_following": IDM braking for the nearest conflict along the
centre line. None of them reverses: an acceleration that would drive the speed below zero is
raised (towards rest where the speed is negative already).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.polyline import polyline_arclength

from .config import PlannerConfig
from .conflicts import ConflictDecision
from .initial_plan import car_following, idm_accelerations, inverse_kinematics, no_reverse_acceleration
from .problem import ProblemInstance
from .reference import LaneReference

START_INITIAL, START_WARM, START_CAR_FOLLOWING = "initial", "warm", "car_following"


@dataclass
class Start:
    """One start of the solver and the problem it decided (conflicts.py)."""

    controls: np.ndarray  #: [T, 2]
    params: np.ndarray  #: [P] its problem (yield limits from its own path)
    reference: LaneReference  #: lane reference points from its path
    decisions: tuple[ConflictDecision, ...]
    cost: float  #: 1/2 ||r||^2 of the start on its problem
    #: [T] the progress term's reference speed is capped by the car-following speed behind the
    #: yielded conflicts (else the speed term pushes against the yield, and the plan looks for
    #: progress it can lose elsewhere, e.g. drifting to the outside of a curve); inf: no cap.
    speed_cap: np.ndarray


def steering_of(control: np.ndarray | None) -> float | None:
    """The steering [rad] of a control (acceleration, steering), None where there is none."""
    return None if control is None else float(control[1])


def no_reverse(controls: np.ndarray, state0: np.ndarray, step_s: float, upper: float) -> np.ndarray:
    """Raise accelerations where they would drive the speed below zero, within the bound `upper`
    (from a negative speed: towards rest, at most `upper`)."""
    controls = np.array(controls, dtype=float)
    v = float(state0[3])
    for t in range(len(controls)):
        controls[t, 0] = no_reverse_acceleration(controls[t, 0], v, step_s, upper)
        v = v + controls[t, 0] * step_s
    return controls


def initial_controls(state0: np.ndarray, initial_traj: np.ndarray, config: PlannerConfig) -> np.ndarray:
    """[T, 2] the "initial" start: inverse kinematics of initial_traj [T, 2] inside the normal bounds."""
    lo, hi = config.control_lower, config.control_upper
    return no_reverse(
        inverse_kinematics(state0, initial_traj, config.step_s, config.wheelbase, lo, hi), state0, config.step_s, hi[0])


def warm_controls(shifted: np.ndarray, state0: np.ndarray, config: PlannerConfig) -> np.ndarray:
    """[T, 2] the "warm" start: the previous plan shifted [T, 2], clipped to the normal bounds."""
    lo, hi = config.control_lower, config.control_upper
    return no_reverse(np.clip(shifted, lo, hi), state0, config.step_s, hi[0])


def car_following_controls(inst: ProblemInstance, limit: np.ndarray, config: PlannerConfig,
                           speeds_only: bool = False) -> np.ndarray:
    """IDM behind `limit` [T] (conflicts.py) along the centre line, controls [T, 2] (or its
    accelerations [T] with speeds_only): with every conflict ahead yielded to
    (conflicts.nearest_conflict_limit), the car-following start."""
    cfg = config
    speed = inst.following_speed
    if speeds_only:
        return idm_accelerations(inst.state0[3], inst.ego_arclength, limit, speed, cfg.conflicts.standstill_gap,
                                 cfg.conflicts.time_gap, cfg.step_s, cfg.control_lower, cfg.control_upper)
    return car_following(inst.state0, inst.line, polyline_arclength(inst.line), inst.ego_arclength, limit, speed,
                         cfg.conflicts.standstill_gap, cfg.conflicts.time_gap, cfg.step_s, cfg.wheelbase,
                         cfg.control_lower, cfg.control_upper, cfg.max_yaw_acceleration,
                         steering_of(inst.previous_control))
