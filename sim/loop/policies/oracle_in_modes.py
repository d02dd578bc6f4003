"""`oracle-in-modes`: the contingency planner on Pioformer's modes with the one nearest the true
future replaced by it, the probabilities unchanged: what the probabilities cost when the mode set
is right.

The true future of a neighbour is the oracle's (oracle.py: highway-env rolled forward 3 s, the
ego following its previous plan). For every neighbour both forecast, the Pioformer mode of the
smallest ADE against it (`nearest_mode`) is replaced by it (`replace_nearest_modes`); every other
mode and every probability stay Pioformer's, so the planner weighs the true future by the
probability Pioformer gave the mode it displaced. The ego's row stays Pioformer's (its top mode
is the planner's initial plan; the ego's future is the plan itself). Agents only one of the two
forecasts keep Pioformer's row, and the perception range beyond the predictor's crop is constant
velocity as for every planner policy (predictors.forecasts_in_range).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from predictor.prediction import Prediction
from sim.loop.policies.oracle import OracleConfig, OraclePlannerPolicy
from sim.loop.policy import Observation


def nearest_mode(modes: np.ndarray, truth: np.ndarray) -> int:
    """The index of the mode of `modes` [K modes, T steps, 2] with the smallest ADE (mean distance over
    the T steps) to `truth` [T, 2]; the first on a tie. ValueError on mismatched shapes or non-finite input."""
    modes, truth = np.asarray(modes, np.float64), np.asarray(truth, np.float64)
    if modes.ndim != 3 or modes.shape[2] != 2 or truth.shape != modes.shape[1:]:
        raise ValueError(f"nearest_mode: modes must be [K, T, 2] and truth [T, 2] of the same T; got {modes.shape} "
                         f"and {truth.shape}")
    if not (np.isfinite(modes).all() and np.isfinite(truth).all()):
        raise ValueError("nearest_mode: modes and truth must be finite")
    ade = np.linalg.norm(modes - truth[None], axis=-1).mean(axis=1)  # [K]
    return int(np.argmin(ade))


def replace_nearest_modes(modes: Prediction, truth: Prediction, ego_row: int) -> tuple[Prediction, np.ndarray]:
    """(`modes` with, in every row but `ego_row` that both predict, the mode nearest `truth`'s first
    mode replaced by it; [N] the replaced mode of each row, -1 where none was).

    modes.traj [N agents, K modes, T steps, 2], truth.traj [N, >= 1, T, 2], the same rows (agents);
    probabilities, the predicted mask and scales are `modes`' own, unchanged.
    """
    traj = np.array(modes.traj, copy=True)
    truth_traj = np.asarray(truth.traj)
    if truth_traj.shape[0] != traj.shape[0] or truth_traj.shape[2:] != traj.shape[2:]:
        raise ValueError(f"replace_nearest_modes: the forecasts disagree in rows or steps: modes {traj.shape}, "
                         f"truth {truth_traj.shape}")
    both = np.asarray(modes.predicted, bool) & np.asarray(truth.predicted, bool)
    replaced = np.full(len(traj), -1, np.int64)
    for row in np.flatnonzero(both):
        if row == ego_row:
            continue
        k = nearest_mode(traj[row], truth_traj[row, 0])
        traj[row, k] = truth_traj[row, 0]
        replaced[row] = k
    return Prediction(traj=traj, probs=np.array(modes.probs, copy=True), predicted=np.array(modes.predicted, copy=True),
                      scales=None if modes.scales is None else np.array(modes.scales, copy=True)), replaced


class OracleInModesPolicy(OraclePlannerPolicy):
    """The planner (the contingency mode: the registry's config) on `modes_predictor`'s modes with the
    nearest one replaced by the oracle's future (module docstring)."""

    def __init__(self, modes_predictor: Any, planner_config: Any = None, config: OracleConfig = OracleConfig()) -> None:
        super().__init__(planner_config=planner_config, config=config)
        self.modes_predictor = modes_predictor

    def forecast(self, observation: Observation) -> Prediction:
        """The modes predictor's forecast of the scene, the mode nearest the oracle's future of each
        neighbour replaced by it (rows = scene agents)."""
        scene = observation.scene()
        truth = super().forecast(observation)
        modes = self.modes_predictor.predict(scene)
        prediction, _ = replace_nearest_modes(modes, truth, int(scene["ego"]))
        return prediction

    def metadata(self) -> dict[str, Any]:
        from sim.loop.policies.predictors import checkpoint_checksum

        return super().metadata() | {"modes_predictor": getattr(self.modes_predictor, "name", None),
                                     "modes_checkpoint_sha256": checkpoint_checksum(self.modes_predictor)}
