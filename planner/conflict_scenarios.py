"""Scripted conflict situations on a straight lane and an arc: the behaviour tests' and the benchmark's.

Each situation is an ego start on its lane's centre line and one or two neighbours whose
motion is a script in the lane's frame (arc length s(t), lateral offset l(t), left
positive), so exact predictions are the script sampled ahead. Every situation but
`unavoidable_stopped_car` is avoidable by braking at -4 m/s^2 from t = 0; the numbers in
each docstring say by how much.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from .planning_input import PlanningInput
from .random_inputs import VEHICLE_SIZE, Lane

#: The arc of the curved variants [m]: sqrt(3 m/s^2 * 80 m) = 15.5 m/s, above every ego speed here.
ARC_RADIUS = 80.0
LANE_WIDTH = 4.0


@dataclass(frozen=True)
class ScriptedVehicle:
    """Motion in the lane frame: s(t), l(t) for times t [N] -> [N] arrays; heading relative to the lane
    from the motion, `standing_heading` [rad] where it does not move."""

    s: Callable[[np.ndarray], np.ndarray]
    l: Callable[[np.ndarray], np.ndarray]
    standing_heading: float = 0.0
    size: tuple[float, float] = VEHICLE_SIZE

    def pose(self, lane: Lane, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(positions [N, 2], headings [N]) in the world frame at times t [N]."""
        t = np.asarray(t, dtype=float)
        s, l = self.s(t), self.l(t)
        h = 1e-3
        ds, dl = (self.s(t + h) - self.s(t - h)) / (2 * h), (self.l(t + h) - self.l(t - h)) / (2 * h)
        # the lane frame is curved: a lateral offset l stretches arc length by (1 - k l)
        k = 0.0 if lane.radius is None else 1.0 / lane.radius
        moving = np.hypot(ds * (1 - k * l), dl) > 1e-3
        rel = np.where(moving, np.arctan2(dl, ds * (1 - k * l)), self.standing_heading)
        return lane.point(s, l), lane.heading(s) + rel


@dataclass(frozen=True)
class ConflictScenario:
    name: str
    lane: Lane
    ego_speed: float
    speed_limit: float
    vehicles: tuple[ScriptedVehicle, ...]
    avoidable: bool = True

    def ego_state(self) -> np.ndarray:
        p = self.lane.point(np.array(0.0))
        return np.array([p[0], p[1], float(self.lane.heading(np.array(0.0))), self.ego_speed])

    def neighbours_at(self, t_now: float, steps: int, step_s: float, modes: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Exact predictions from t_now: (traj [M, K, T, 2] all modes equal, heading now [M], positions now [M, 2])."""
        times = t_now + step_s * np.arange(1, steps + 1)
        traj = np.stack([np.repeat(v.pose(self.lane, times)[0][None], modes, axis=0) for v in self.vehicles])
        now = [v.pose(self.lane, np.array([t_now])) for v in self.vehicles]
        return traj, np.array([h[0] for _, h in now]), np.array([p[0] for p, _ in now])

    def planning_input(self, ego_state: np.ndarray, t_now: float, steps: int = 30, step_s: float = 0.1,
                       modes: int = 6, previous_control: np.ndarray | None = None) -> PlanningInput:
        traj, heading, _ = self.neighbours_at(t_now, steps, step_s, modes)
        m = len(self.vehicles)
        return PlanningInput(
            ego_state=np.asarray(ego_state, float), ego_size=VEHICLE_SIZE, reference_line=self.lane.centre_line(),
            speed_limit=self.speed_limit, neighbour_traj=traj, neighbour_probs=np.full((m, modes), 1.0 / modes),
            neighbour_size=np.array([v.size for v in self.vehicles], dtype=float), neighbour_heading=heading,
            previous_control=previous_control)


def _braking(s0: float, v0: float, decel: float) -> Callable[[np.ndarray], np.ndarray]:
    """s(t) of a car braking at decel (> 0) from v0 to a stop."""
    t_stop = v0 / decel

    def s(t):
        tc = np.clip(t, 0.0, t_stop)
        return s0 + v0 * tc - 0.5 * decel * tc ** 2
    return s


def _const(value: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda t: np.full(np.shape(t), value, dtype=float)


def _linear(x0: float, rate: float) -> Callable[[np.ndarray], np.ndarray]:
    return lambda t: x0 + rate * np.asarray(t, dtype=float)


def _ramp(x0: float, x1: float, t0: float, t1: float) -> Callable[[np.ndarray], np.ndarray]:
    """x0 until t0, smoothly (cosine) to x1 at t1, then x1."""
    def f(t):
        u = np.clip((np.asarray(t, dtype=float) - t0) / (t1 - t0), 0.0, 1.0)
        return x0 + (x1 - x0) * 0.5 * (1 - np.cos(np.pi * u))
    return f


def _crossing(side: float, ego_speed: float, cross_s: float, speed: float) -> ScriptedVehicle:
    """A car crossing the lane at arc length cross_s, from the right (side -1) or the left (+1),
    timed so its front reaches the ego's corridor when the ego's front, at constant speed, gets there."""
    t_meet = (cross_s - 1.0 - 2.5) / ego_speed
    l0 = side * (1.0 + 2.5 + speed * t_meet)
    return ScriptedVehicle(s=_const(cross_s), l=_linear(l0, -side * speed), standing_heading=-side * np.pi / 2)


def scenarios(curved: bool) -> list[ConflictScenario]:
    """The scripted conflicts (braking, stopped and crossing cars, cut-in, merge, oncoming) on one lane
    (straight, or an arc of ARC_RADIUS turning left)."""
    lane = Lane(ARC_RADIUS if curved else None)
    tag = "arc" if curved else "straight"
    out = [
        # Lead 20 m ahead at 15 m/s braking at -6 to a stop at s = 38.75; braking at -4 stops the
        # ego's front at 30.6 m, 5.6 m behind its rear.
        ConflictScenario(f"lead_braking_{tag}", lane, 15.0, 15.0,
                         (ScriptedVehicle(s=_braking(20.0, 15.0, 6.0), l=_const(0.0)),)),
        # Stopped 40 m ahead: braking at -4 stops the front 6.9 m behind its rear.
        ConflictScenario(f"stopped_in_lane_{tag}", lane, 15.0, 15.0,
                         (ScriptedVehicle(s=_const(40.0), l=_const(0.0)),)),
        # Standing across the lane 25 m ahead, ego at 10 m/s: braking at -4 stops 9 m short of it.
        ConflictScenario(f"standing_across_{tag}", lane, 10.0, 10.0,
                         (ScriptedVehicle(s=_const(25.0), l=_const(0.0), standing_heading=np.pi / 2),)),
        # Crossing at s = 30 at 8 m/s, meeting the ego at 10 m/s; braking at -4 stops 14 m short.
        ConflictScenario(f"crossing_right_{tag}", lane, 10.0, 10.0, (_crossing(-1.0, 10.0, 30.0, 8.0),)),
        ConflictScenario(f"crossing_left_{tag}", lane, 10.0, 10.0, (_crossing(1.0, 10.0, 30.0, 8.0),)),
        # From the left lane 12 m ahead (7 m bumper to bumper) at 10 m/s, into the ego's lane over
        # 0.5-2.5 s; the ego at 14 m/s closes 4 m/s: braking at -4 for 1 s matches its speed after 2 m.
        ConflictScenario(f"cut_in_{tag}", lane, 14.0, 14.0,
                         (ScriptedVehicle(s=_linear(12.0, 10.0), l=_ramp(LANE_WIDTH, 0.0, 0.5, 2.5)),)),
        # On-ramp merge from the right (6 m out) into the lane at s = 30-45 at 12 m/s, alongside the
        # ego's path at the same time; braking at -4 lets it in 10 m ahead.
        ConflictScenario(f"on_ramp_merge_{tag}", lane, 12.0, 12.0,
                         (ScriptedVehicle(s=_linear(6.0, 12.0), l=_ramp(-6.0, 0.0, 1.0, 3.0)),)),
        # A lead at 4 m/s 30 m ahead and a car crossing from the right at s = 18.
        ConflictScenario(f"slow_lead_and_crossing_{tag}", lane, 10.0, 10.0,
                         (ScriptedVehicle(s=_linear(30.0, 4.0), l=_const(0.0)), _crossing(-1.0, 10.0, 18.0, 7.0))),
        # Oncoming in the left lane at 15 m/s, 70 m ahead: the ego keeps its lane and speed.
        ConflictScenario(f"oncoming_adjacent_{tag}", lane, 15.0, 15.0,
                         (ScriptedVehicle(s=_linear(70.0, -15.0), l=_const(LANE_WIDTH)),)),
    ]
    return out


def unavoidable_stopped_car(curved: bool = False) -> ConflictScenario:
    """A stopped car appearing 8 m ahead (centre to centre, 3 m bumper to bumper) of an ego at 15 m/s."""
    lane = Lane(ARC_RADIUS if curved else None)
    return ConflictScenario("unavoidable_stopped_car", lane, 15.0, 15.0,
                            (ScriptedVehicle(s=_const(8.0), l=_const(0.0)),), avoidable=False)
