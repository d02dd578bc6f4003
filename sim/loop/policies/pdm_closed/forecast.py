"""The other agents' forecasts over PDM-Closed's horizon (tuplan_garage's PDMObservation): from a
predictor's `Prediction` of a scene, the ego left out, modes shorter than the horizon continued
at their last velocity, with each step's heading and velocity; learned forecasts completed with
the constant-velocity ones of the agents the predictor does not see (`Forecast.merged_with`)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from predictor.prediction import Prediction
from predictor.sample import STEP_S

#: A mode's step shorter than this keeps the agent's current heading [m].
MOVING_STEP_M = 1e-3


@dataclass
class Forecast:
    """The others' forecasts, PDM's horizon: positions [M, K, H, 2], probabilities [M, K] (rows sum
    to 1), headings [M, K, H] (from motion; the current heading where a mode stands), sizes [M, 2]."""

    traj: np.ndarray
    probs: np.ndarray
    heading: np.ndarray
    size: np.ndarray
    now: np.ndarray  #: [M, 2] positions at the current step
    velocity: np.ndarray  #: [M, K, H, 2] per-step velocity [m/s] (the step's displacement / dt)
    ids: np.ndarray  #: [M] vehicle ids

    def merged_with(self, other: "Forecast") -> "Forecast":
        """These forecasts plus `other`'s agents that these lack (by id); the fewer modes are padded
        with copies of the last one at probability 0."""
        extra = ~np.isin(other.ids, self.ids)
        K = max(self.probs.shape[1], other.probs.shape[1])

        def modes(a: np.ndarray) -> np.ndarray:  # [M, k, ...] -> [M, K, ...]
            return a if a.shape[1] == K else np.concatenate([a, np.repeat(a[:, -1:], K - a.shape[1], axis=1)], 1)

        def probs(p: np.ndarray) -> np.ndarray:
            return np.pad(p, ((0, 0), (0, K - p.shape[1])))

        return Forecast(
            traj=np.concatenate([modes(self.traj), modes(other.traj[extra])]),
            probs=np.concatenate([probs(self.probs), probs(other.probs[extra])]),
            heading=np.concatenate([modes(self.heading), modes(other.heading[extra])]),
            size=np.concatenate([self.size, other.size[extra]]),
            now=np.concatenate([self.now, other.now[extra]]),
            velocity=np.concatenate([modes(self.velocity), modes(other.velocity[extra])]),
            ids=np.concatenate([self.ids, other.ids[extra]]))

    @classmethod
    def from_prediction(cls, prediction: Prediction, scene: dict, horizon: int, step_s: float = STEP_S) -> "Forecast":
        """The predicted agents but the ego; modes shorter than `horizon` continue at their last velocity."""
        ego = int(scene["ego"])
        rows = np.flatnonzero(np.asarray(prediction.predicted, bool) & (np.arange(prediction.num_agents) != ego))
        traj = np.asarray(prediction.traj, np.float64)[rows]  # [M, K, T, 2]
        probs = np.asarray(prediction.probs, np.float64)[rows]
        now = np.asarray(scene["agent_pos"], np.float64)[rows, -1]  # [M, 2]
        heading_now = np.asarray(scene["agent_heading"], np.float64)[rows, -1]
        ok = np.all(np.isfinite(traj), axis=(2, 3)) & np.isfinite(probs) & (probs > 0)
        probs = np.where(ok, probs, 0.0)
        keep = probs.sum(1) > 0
        traj, probs, now, heading_now, rows = traj[keep], probs[keep], now[keep], heading_now[keep], rows[keep]
        traj = np.where(ok[keep][..., None, None], traj, now[:, None, None, :])
        probs = probs / probs.sum(1, keepdims=True)
        T = traj.shape[2]
        if T < horizon:
            last_v = traj[:, :, -1] - (traj[:, :, -2] if T >= 2 else now[:, None])
            ahead = np.arange(1, horizon - T + 1)[None, None, :, None]
            traj = np.concatenate([traj, traj[:, :, -1:] + last_v[:, :, None] * ahead], axis=2)
        traj = traj[:, :, :horizon]
        full = np.concatenate([np.broadcast_to(now[:, None, None], traj[:, :, :1].shape), traj], axis=2)
        step = np.diff(full, axis=2)  # [M, K, H, 2]
        moving = np.linalg.norm(step, axis=-1) > MOVING_STEP_M
        heading = np.where(moving, np.arctan2(step[..., 1], step[..., 0]), heading_now[:, None, None])
        size = np.asarray(scene["agent_size"], np.float64)[rows]
        ids = np.asarray(scene["agent_id"])[rows]
        return cls(traj=traj, probs=probs, heading=heading, size=size, now=now, velocity=step / step_s, ids=ids)

    @property
    def num_agents(self) -> int:
        return int(self.traj.shape[0])
