"""History buffer window -> the scene sample of `predictor/sample.py` (vectorised numpy).

Two entry points, one conversion:

* `extract_sample(history, lanes, focal_id, t0, ...)`: a dataset sample, steps
  [t0, t0 + 50): 20 history + 30 future, centred on `focal_id`;
* `extract_scene(history, lanes, ego_id, t_now, ...)`: the closed-loop scene, the 20 steps
  ending at `t_now` (default: the latest step), centred on the ego; no future.

Agents: the centre vehicle plus every vehicle with at least one valid history step whose
position at its last valid history step lies within `radius` of the centre vehicle's
position at the last history step (`CROP_RADIUS_M` in the closed loop; a dataset window uses
`WINDOW_RADIUS_M`, sim/data/dataset.py). Rows are in ascending vehicle id. Steps where a vehicle is
absent (or before step 0 of the episode) are invalid, with position and heading 0.

Lanes: every lane segment whose midpoint is within `LANE_RADIUS_M` of any included agent's
position at its last valid history step (HiVT's local radius, so the predictor's lane-agent
edges within 50 m are complete for every agent).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from predictor.config import ModelConfig
from predictor.sample import AGENT_TYPES, FUTURE_STEPS, HISTORY_STEPS, TOTAL_STEPS, last_valid_index

if TYPE_CHECKING:  # annotations only: the dataset's settings and statistics import this module without highway-env
    from sim.scene.env import HistoryBuffer
    from sim.scene.lanes import LaneMap

#: Agents within this distance of the centre (focal / ego) vehicle are in the sample [m]: the
#: closed loop's crop around the ego (extract_scene), the agents a policy's predictor forecasts.
CROP_RADIUS_M = 50.0
#: The predictor's local radius [m] (its agent-agent and lane-agent edges, predictor/config.py
#: `ModelConfig.local_radius`): an agent's neighbourhood as the predictor sees it.
LOCAL_RADIUS_M = float(ModelConfig.local_radius)
#: A dataset window holds every vehicle within this distance of its centre [m]: the closed loop's
#: crop plus the predictor's local radius, so every agent within CROP_RADIUS_M of the centre has its
#: whole local neighbourhood in the window.
WINDOW_RADIUS_M = CROP_RADIUS_M + LOCAL_RADIUS_M
#: A dataset window scores (labels) its agents within this distance of its centre [m]: the window
#: radius less the local radius (= CROP_RADIUS_M), the agents whose neighbourhood is complete.
SCORE_RADIUS_M = WINDOW_RADIUS_M - LOCAL_RADIUS_M
#: Lane segments within this distance of any included agent are in the sample [m].
LANE_RADIUS_M = 50.0
_VEHICLE_TYPE = AGENT_TYPES.index("vehicle")


class ExtractionError(ValueError):
    """The requested window cannot be cut (centre vehicle absent at the last history step, ...)."""


def extract_window(
    history: HistoryBuffer,
    lanes: LaneMap,
    center_id: int,
    t_start: int,
    steps: int,
    *,
    scene: str,
    seed: int,
    ego_id: int = -1,
    level: int = 0,
    radius: float = CROP_RADIUS_M,
    lane_radius: float = LANE_RADIUS_M,
    history_steps: int = HISTORY_STEPS,
) -> dict:
    """Cut steps [t_start, t_start + steps) around `center_id` (see the module docstring).

    `history_steps` is the number of leading steps that count as history (agent selection and
    lane crop use the last of them). Returns a sample dict per predictor/sample.py.
    """
    nv = history.num_vehicles
    if not 0 <= center_id < nv:
        raise ExtractionError(f"vehicle id {center_id} is not in the history (ids 0..{nv - 1})")
    t_last = t_start + history_steps - 1
    if not 0 <= t_last < history.num_steps or not history.valid[t_last, center_id]:
        raise ExtractionError(
            f"vehicle {center_id} is not observed at step {t_last} (history has {history.num_steps} steps)"
        )
    ts = np.arange(t_start, t_start + steps)
    inside = (ts >= 0) & (ts < history.num_steps)
    t_in = ts[inside]

    hist = np.zeros((history_steps, nv), bool)
    h_inside = inside[:history_steps]
    hist[h_inside] = history.valid[ts[:history_steps][h_inside], :nv]
    has_hist = hist.any(axis=0)
    last = last_valid_index(hist.T)  # last valid history index per vehicle
    last_pos = history.pos[ts[last].clip(0, history.num_steps - 1), np.arange(nv)]
    center = history.pos[t_last, center_id]
    d2 = ((last_pos - center) ** 2).sum(-1)
    sel = has_hist & (d2 <= radius * radius)
    sel[center_id] = True
    ids = np.flatnonzero(sel)

    n = ids.size
    valid = np.zeros((n, steps), bool)
    pos = np.zeros((n, steps, 2), np.float32)
    heading = np.zeros((n, steps), np.float32)
    if t_in.size:
        v = history.valid[t_in][:, ids].T  # [n, T_in]
        valid[:, inside] = v
        pos[:, inside] = np.where(v[..., None], history.pos[t_in][:, ids].transpose(1, 0, 2), 0.0)
        heading[:, inside] = np.where(v, history.heading[t_in][:, ids].T, 0.0)

    seg = lanes.crop(last_pos[ids], lane_radius)
    lane_start, lane_vec, lane_attr = lanes.segments(seg)
    where_ego = np.flatnonzero(ids == ego_id) if ego_id >= 0 else np.zeros(0, np.int64)
    return {
        "agent_pos": pos,
        "agent_heading": heading,
        "agent_valid": valid,
        "agent_size": history.size[ids].astype(np.float32),
        "agent_type": np.full(n, _VEHICLE_TYPE, np.int64),
        "agent_id": ids.astype(np.int64),
        "focal": np.int64(np.searchsorted(ids, center_id)),
        "ego": np.int64(where_ego[0] if where_ego.size else -1),
        "lane_start": np.ascontiguousarray(lane_start),
        "lane_vec": np.ascontiguousarray(lane_vec),
        "lane_attr": np.ascontiguousarray(lane_attr),
        "level": np.int64(level),
        "scene": str(scene),
        "seed": np.int64(seed),
        "t0": np.int64(t_start),
    }


def extract_sample(
    history: HistoryBuffer,
    lanes: LaneMap,
    focal_id: int,
    t0: int,
    *,
    scene: str,
    seed: int,
    level: int,
    ego_id: int = -1,
    radius: float = CROP_RADIUS_M,
    lane_radius: float = LANE_RADIUS_M,
) -> dict:
    """A dataset sample: steps [t0, t0 + 50) (20 history + 30 future) around `focal_id`."""
    if t0 < 0 or t0 + TOTAL_STEPS > history.num_steps:
        raise ExtractionError(
            f"window [{t0}, {t0 + TOTAL_STEPS}) is outside the history's {history.num_steps} steps"
        )
    return extract_window(
        history, lanes, focal_id, t0, HISTORY_STEPS + FUTURE_STEPS, scene=scene, seed=seed,
        ego_id=ego_id, level=level, radius=radius, lane_radius=lane_radius,
    )


def extract_scene(
    history: HistoryBuffer,
    lanes: LaneMap,
    ego_id: int,
    t_now: int | None = None,
    *,
    scene: str,
    seed: int,
    level: int = 0,
    radius: float = CROP_RADIUS_M,
    lane_radius: float = LANE_RADIUS_M,
) -> dict:
    """The closed-loop scene: the 20 steps ending at `t_now` (default: the latest), centred on the
    ego (`focal` = `ego` = its row). Steps before the episode's step 0 are invalid."""
    if t_now is None:
        t_now = history.num_steps - 1
    return extract_window(
        history, lanes, ego_id, t_now - HISTORY_STEPS + 1, HISTORY_STEPS, scene=scene, seed=seed,
        ego_id=ego_id, level=level, radius=radius, lane_radius=lane_radius,
    )


def scene_from_env(env, level: int | None = None, **kwargs) -> dict:
    """`extract_scene` for a live `SceneEnv` at its current step (level defaults to the scenario's)."""
    return extract_scene(
        env.history, env.lanes, env.ego_id, scene=env.scenario.name, seed=env.seed,
        level=int(env.scenario.level if level is None else level), **kwargs,
    )


# --------------------------------------------------------------------------- frames
def to_local(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """World points [..., 2] -> the frame at `origin` rotated by `heading` (x along the heading)."""
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(points, np.float64) - np.asarray(origin, np.float64)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world(points: np.ndarray, origin: np.ndarray, heading: float) -> np.ndarray:
    """The inverse of `to_local`."""
    c, s = np.cos(heading), np.sin(heading)
    p = np.asarray(points, np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], axis=-1) + np.asarray(origin, np.float64)
