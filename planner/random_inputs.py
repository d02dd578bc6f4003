"""Random planning problems on straight and circular lanes, for the tests and `pioformer bench planner`.

Lane frame: the ego's lane passes through the origin heading along +x; a curved lane is
an arc of radius R turning left (towards +y). Neighbours drive along lanes at lateral
offsets of one lane width, each with K modes that differ in speed and lateral drift.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .planner import Plan
from .planning_input import PlanningInput

LANE_WIDTH = 4.0  #: [m], highway-env's default
LINE_SPACING = 2.0  #: [m] between centre-line points (as sim samples lanes)
LINE_BEHIND = 20.0  #: [m] of centre line behind the ego
LINE_AHEAD = 140.0  #: [m] ahead (30 steps at 25 m/s is 75 m)
VEHICLE_SIZE = (5.0, 2.0)  #: highway-env's LENGTH, WIDTH
#: Neighbours start at least this far [m] from the ego's centre (no overlap at t = 0).
MIN_START_GAP = 7.0
#: Noise [m] on the ego's top-mode prediction (inverse kinematics must cope with 5 cm).
PREDICTION_NOISE = 0.05
#: Next-cycle perturbation of the neighbours' predictions [m] (bench "warm" cycles).
NEXT_CYCLE_NOISE = 0.1


@dataclass(frozen=True)
class Lane:
    """A straight (radius None) or left-turning circular lane through the origin along +x."""

    radius: float | None

    def point(self, s: np.ndarray, lateral: np.ndarray | float = 0.0) -> np.ndarray:
        """[..., 2] position at arc length s and signed lateral offset (left positive)."""
        s = np.asarray(s, dtype=float)
        lateral = np.broadcast_to(np.asarray(lateral, dtype=float), s.shape)
        if self.radius is None:
            return np.stack([s, lateral], axis=-1)
        angle = s / self.radius
        r = self.radius - lateral
        return np.stack([r * np.sin(angle), self.radius - r * np.cos(angle)], axis=-1)

    def heading(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return np.zeros_like(s) if self.radius is None else s / self.radius

    def centre_line(self) -> np.ndarray:
        """[P, 2] centre-line points every LINE_SPACING metres."""
        s = np.arange(-LINE_BEHIND, LINE_AHEAD + 1e-9, LINE_SPACING)
        return self.point(s)


def random_input(rng: np.random.Generator, curved: bool, neighbours: int = 10, modes: int = 6,
                 steps: int = 30, step_s: float = 0.1, radius_range: tuple[float, float] = (30.0, 60.0)
                 ) -> PlanningInput:
    """One random problem: ego near its lane centre, `neighbours` x `modes` predictions around it."""
    lane = Lane(float(rng.uniform(*radius_range)) if curved else None)
    speed = float(rng.uniform(5.0, 18.0))
    offset = float(rng.uniform(-1.0, 1.0))
    x0 = lane.point(np.array(0.0), offset)
    psi0 = float(lane.heading(np.array(0.0)) + rng.uniform(-0.08, 0.08))
    ego_state = np.array([x0[0], x0[1], psi0, speed])
    t = step_s * np.arange(1, steps + 1)
    # The ego's "top mode": along the lane at a slightly different speed, back towards the centre.
    ego_speed = speed * float(rng.uniform(0.85, 1.1))
    ego_lat = offset * np.exp(-t / 1.5)
    initial = lane.point(ego_speed * t, ego_lat) + rng.normal(0, PREDICTION_NOISE, (steps, 2))

    traj = np.zeros((neighbours, modes, steps, 2))
    for j in range(neighbours):
        while True:
            s0 = float(rng.uniform(-25.0, 60.0))
            l0 = LANE_WIDTH * int(rng.integers(-1, 2)) + float(rng.normal(0, 0.3))
            if np.linalg.norm(lane.point(np.array(s0), l0) - x0) > MIN_START_GAP:
                break
        v = float(rng.uniform(0.0, 20.0))
        for k in range(modes):
            vk = max(v + float(rng.normal(0, 2.0)), 0.0)
            drift = float(rng.normal(0, 1.0))  # lateral displacement over the horizon [m]
            traj[j, k] = lane.point(s0 + vk * t, l0 + drift * t / t[-1])
    probs = rng.dirichlet(np.ones(modes), size=neighbours)
    return PlanningInput(
        ego_state=ego_state, ego_size=VEHICLE_SIZE, reference_line=lane.centre_line(),
        speed_limit=float(rng.uniform(10.0, 25.0)), neighbour_traj=traj, neighbour_probs=probs,
        neighbour_size=np.tile(np.array(VEHICLE_SIZE), (neighbours, 1)), initial_traj=initial)


def next_cycle(inp: PlanningInput, plan: Plan, rng: np.random.Generator) -> PlanningInput:
    """The next step's input: the ego moved along its plan, predictions shifted one step and perturbed."""
    traj = np.asarray(inp.neighbour_traj)
    shifted = np.concatenate([traj[:, :, 1:], 2 * traj[:, :, -1:] - traj[:, :, -2:-1]], axis=2)
    shifted = shifted + rng.normal(0, NEXT_CYCLE_NOISE, shifted.shape) if traj.size else shifted
    initial = None
    if inp.initial_traj is not None:
        it = np.asarray(inp.initial_traj)
        initial = np.concatenate([it[1:], 2 * it[-1:] - it[-2:-1]], axis=0)
    return replace(inp, ego_state=plan.states[0].copy(), neighbour_traj=shifted, initial_traj=initial,
                   previous_control=plan.controls[0].copy())
