"""Hand-built episode logs for the closed-loop metric, log and report tests."""
from __future__ import annotations

import numpy as np

from sim.loop.episode_log import EpisodeLog, EpisodeRecorder
from sim.scene.state import VehicleState

STEP_S = 0.1
LANE_LENGTH_M = 400.0


def straight_lanes(lanes: int = 2, width: float = 4.0) -> list[np.ndarray]:
    xs = np.linspace(0.0, LANE_LENGTH_M, 201)
    return [np.stack([xs, np.full_like(xs, i * width)], axis=1) for i in range(lanes)]


def build_log(
    tracks: dict[int, np.ndarray],
    ego_id: int = 0,
    crashed: dict[int, int] | None = None,
    warmup_steps: int = 0,
    predictions: dict[int, np.ndarray] | None = None,
    termination: str = "duration",
    policy: str = "cv-planner",
    size: tuple[float, float] = (5.0, 2.0),
    speed_limit: float = 30.0,
    realised: bool = False,
    lanes: list[np.ndarray] | None = None,
) -> EpisodeLog:
    """A log from `tracks` {vehicle id: [S, 4] x, y, psi, v (NaN rows = absent)}.

    `crashed` {id: first crashed step}; `predictions` {step: [N vehicles, K, T, 2]} for
    every vehicle of `tracks` in id order (all present at that step). `realised`: record the ego's
    realised acceleration and yaw rate from its track's differences, as sim/loop/episode.py does
    (without them the log reads as one of format 2). `lanes`: 4 m lanes' centre lines (default
    `straight_lanes()`); the route follows the first.
    """
    crashed = crashed or {}
    steps = len(next(iter(tracks.values())))
    lanes = straight_lanes() if lanes is None else lanes
    rec = EpisodeRecorder(
        meta={"scenario": "test", "policy": policy, "seed": 0, "level": "slight"},
        ego_id=ego_id, lanes=lanes, lane_widths=[4.0] * len(lanes), route_line=lanes[0], step_s=STEP_S,
        lane_speed_limits=[speed_limit] * len(lanes),
    )
    ids = sorted(tracks)
    for s in range(steps):
        vehicles = [
            VehicleState(vid, *map(float, tracks[vid][s]), length=size[0], width=size[1],
                         crashed=vid in crashed and s >= crashed[vid])
            for vid in ids if np.isfinite(tracks[vid][s]).all()
        ]
        active = s >= warmup_steps
        rec.record_state(s, vehicles, policy_active=active)
        if active and s < steps - 1:
            traj = None if predictions is None else predictions.get(s)
            rec.record_decision(
                s, control=np.zeros(2), pred_vehicle_ids=None if traj is None else np.array(ids),
                pred_traj=traj, pred_probs=None if traj is None else np.full(traj.shape[:2], 1.0 / traj.shape[1]),
                plan_states=np.zeros((30, 4)), plan_cost=1.0, plan_fallback="", plan_iterations=3,
                timings={"extract": 0.001, "predict": 0.002, "plan": 0.01},
            )
            rec.record_sim_time(s, 0.005)
        if realised and s < steps - 1:
            now, nxt = tracks[ego_id][s], tracks[ego_id][s + 1]
            rec.record_realised_motion(s, (nxt[3] - now[3]) / STEP_S, (nxt[2] - now[2]) / STEP_S)
    return rec.finish(termination)


def constant_speed_track(x0: float, y0: float, v: float, steps: int, heading: float = 0.0) -> np.ndarray:
    t = np.arange(steps) * STEP_S
    return np.stack([x0 + v * t * np.cos(heading), y0 + v * t * np.sin(heading),
                     np.full(steps, heading), np.full(steps, v)], axis=1)
