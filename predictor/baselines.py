"""Baseline predictors behind the closed-loop interface: constant velocity.

The constant-velocity predictor extrapolates each agent's last observed velocity
(position difference of its last two valid history steps, divided by their time gap)
for FUTURE_STEPS steps. All K modes are IDENTICAL with uniform probabilities 1/K: the
plain constant-velocity baseline, so that minFDE6 of CV is the single-hypothesis error.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from predictor.prediction import Prediction
from predictor.sample import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES, STEP_S, validate_sample


def last_two_valid(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For history validity [N, T] bool: (last index, previous valid index, has_two [N] bool).

    Indices are -1 where no such step exists.
    """
    n, t = valid.shape
    steps = np.arange(t)[None, :]
    last = np.where(valid, steps, -1).max(axis=1)  # [N]
    before_last = valid & (steps < last[:, None])
    prev = np.where(before_last, steps, -1).max(axis=1)  # [N]
    return last, prev, (last == t - 1) & (prev >= 0)


@dataclass
class ConstantVelocityPredictor:
    """Constant-velocity extrapolation; K identical modes with probability 1/K each.

    An agent is predicted when it is observed at the last history step and at one
    earlier step (the same rule as the Pioformer reader); others get NaN rows.
    """

    num_modes: int = NUM_MODES
    future_steps: int = FUTURE_STEPS
    step_s: float = STEP_S
    name: str = "cv"

    def predict(self, scene: Mapping[str, Any]) -> Prediction:
        validate_sample(scene)
        given = np.asarray(scene["agent_pos"])
        valid = np.asarray(scene["agent_valid"], dtype=bool)[:, :HISTORY_STEPS]  # [N, 20]
        # float64 arithmetic, invalid steps zeroed (they may hold NaN): a scene far from the origin
        # keeps its precision; the result is float64 for float64 input (float32 otherwise).
        pos = np.where(valid[..., None], given[:, :HISTORY_STEPS].astype(np.float64), 0.0)  # [N, 20, 2]
        out_dtype = np.float64 if given.dtype == np.float64 else np.float32
        n = pos.shape[0]
        last, prev, predicted = last_two_valid(valid)
        rows = np.arange(n)
        safe_last, safe_prev = np.maximum(last, 0), np.maximum(prev, 0)
        gap = np.maximum(safe_last - safe_prev, 1)[:, None]  # [N, 1] steps between the two
        velocity = (pos[rows, safe_last] - pos[rows, safe_prev]) / gap  # [N, 2] metres per step
        horizon = np.arange(1, self.future_steps + 1, dtype=np.float64)[None, :, None]  # [1, T, 1]
        traj = pos[rows, safe_last][:, None, :] + velocity[:, None, :] * horizon  # [N, T, 2]
        traj = np.repeat(traj[:, None], self.num_modes, axis=1)  # [N, K, T, 2]
        probs = np.full((n, self.num_modes), 1.0 / self.num_modes)
        traj[~predicted] = np.nan
        probs[~predicted] = np.nan
        return Prediction(traj=traj.astype(out_dtype), probs=probs.astype(out_dtype), predicted=predicted)
