"""What every predictor returns, and the interface closed-loop code calls."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Protocol

import numpy as np


@dataclass
class Prediction:
    """Multi-modal predictions for the agents of one scene, world frame.

    Rows follow the scene's agent order. Agents that could not be predicted (fewer than
    two valid history steps, or not observed at the last history step) have
    `predicted[i] = False` and NaN rows; consumers must mask them.
    """

    traj: np.ndarray  #: [N agents, K modes, T steps, 2] positions
    probs: np.ndarray  #: [N, K], each predicted row sums to 1
    predicted: np.ndarray  #: [N] bool
    scales: np.ndarray | None = None  #: [N, K, T, 2] Laplace scales, None for deterministic baselines

    @property
    def num_agents(self) -> int:
        return int(self.traj.shape[0])

    def top_mode(self, agent: int) -> np.ndarray:
        """[T, 2] trajectory of `agent`'s most probable mode."""
        return self.traj[agent, int(np.argmax(self.probs[agent]))]


class TrajectoryPredictor(Protocol):
    """Anything that turns a closed-loop scene (predictor/sample.py, history only) into a Prediction."""

    name: str

    def predict(self, scene: Mapping[str, Any]) -> Prediction:
        ...
