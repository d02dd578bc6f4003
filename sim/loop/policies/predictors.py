"""The forecasters the planner-based policies plan on, built by kind (`build_predictor`): the
shipped learned checkpoints (pioformer, ctn), constant velocity, and the held-still wrapper; and
the forecast of the whole perception range (`forecasts_in_range`): the forecaster's own rows for
the agents of its 50 m crop, constant velocity for the agents beyond it.

This module imports neither torch nor highway-env at import time (the report lists policy
names without them); a predictor is built on demand by `build_predictor`.
"""
from __future__ import annotations

from typing import Any, Callable, Literal, Mapping, get_args

import numpy as np

from sim.errors import ArgumentError

#: The commands that train the checkpoints the learned policies need (predictor/train.py).
TRAIN_COMMAND = "pioformer generate --out data/sim && pioformer train --data data/sim --out runs/train --stage all"
CTN_TRAIN_COMMAND = "pioformer train --data data/sim --out runs/train-ctn --variant ctn"

#: The predictors a planner policy can plan on: the shipped learned checkpoints, or constant velocity.
PredictorKind = Literal["pioformer", "ctn", "cv"]
PREDICTOR_KINDS: tuple[str, ...] = get_args(PredictorKind)
#: The kinds that load a shipped checkpoint (and so can be missing).
LEARNED_PREDICTORS: tuple[str, ...] = ("pioformer", "ctn")


class StationaryNeighbours:
    """Wraps a predictor: every agent but the ego is predicted standing at its last position.

    The ego row keeps the wrapped predictor's forecast (the planner's initial plan).
    """

    def __init__(self, base: Any) -> None:
        self.base = base
        self.name = f"{getattr(base, 'name', 'predictor')}-static"

    def predict(self, scene: Mapping[str, Any]):
        from predictor.prediction import Prediction

        pred = self.base.predict(scene)
        ego = int(scene["ego"])
        pos = np.asarray(scene["agent_pos"], np.float64)
        valid = np.asarray(scene["agent_valid"], bool)
        last = valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1)  # [N] last valid step
        here = pos[np.arange(len(pos)), last]  # [N, 2]
        traj = np.broadcast_to(here[:, None, None, :], pred.traj.shape).astype(np.float32).copy()
        probs = np.full(pred.probs.shape, 1.0 / pred.probs.shape[1], np.float32)
        traj[~pred.predicted] = np.nan
        probs[~pred.predicted] = np.nan
        if 0 <= ego < len(traj):
            traj[ego], probs[ego] = pred.traj[ego], pred.probs[ego]
        return Prediction(traj=traj, probs=probs, predicted=pred.predicted.copy(), scales=None)


def forecasts_in_range(near: Any, near_scene: Mapping[str, Any], wide_scene: Mapping[str, Any]) -> Any:
    """The Prediction of every agent of `wide_scene` (the policy's perception range): for the agents of
    `near_scene` (the forecaster's crop; the same vehicle by `agent_id`) `near`'s own rows, for the rest
    predictor.baselines.ConstantVelocityPredictor's (with `near`'s K modes and T steps), as PDM-Closed's
    observation forecasts far agents.

    traj [N wide agents, K modes, T steps, 2], probs [N, K], predicted [N]; scales [N, K, T, 2] when `near`
    has them (the constant-velocity rows 0).
    """
    from predictor.baselines import ConstantVelocityPredictor
    from predictor.prediction import Prediction

    near_ids = np.asarray(near_scene["agent_id"])
    wide_ids = np.asarray(wide_scene["agent_id"])
    traj, probs = np.asarray(near.traj), np.asarray(near.probs)
    row_of = {int(v): i for i, v in enumerate(near_ids)}
    rows = np.array([row_of.get(int(v), -1) for v in wide_ids], np.int64)  # [N] near row, -1 beyond the crop
    if rows.size and (rows >= 0).all() and len(near_ids) == len(wide_ids) and np.array_equal(near_ids, wide_ids):
        return near
    _, modes, steps, _ = traj.shape
    far = ConstantVelocityPredictor(num_modes=modes, future_steps=steps).predict(wide_scene)
    inside = rows >= 0
    out_traj = np.asarray(far.traj, traj.dtype).copy()
    out_probs = np.asarray(far.probs, probs.dtype).copy()
    predicted = np.asarray(far.predicted, bool).copy()
    out_traj[inside], out_probs[inside] = traj[rows[inside]], probs[rows[inside]]
    predicted[inside] = np.asarray(near.predicted, bool)[rows[inside]]
    scales = None
    if near.scales is not None:
        scales = np.zeros(out_traj.shape, np.asarray(near.scales).dtype)
        scales[inside] = np.asarray(near.scales)[rows[inside]]
    return Prediction(traj=out_traj, probs=out_probs, predicted=predicted, scales=scales)


def _load_learned(kind: str) -> Callable[[], Any]:
    def load() -> Any:
        import predictor

        command = CTN_TRAIN_COMMAND if kind == "ctn" else TRAIN_COMMAND
        try:
            model = predictor.load_pretrained(kind)
        except (ImportError, FileNotFoundError, ValueError) as exc:
            raise FileNotFoundError(
                f"the '{kind}' policy needs the shipped {kind} checkpoint, which could not be loaded ({exc}); "
                f"train one with `{command}` and ship its best.pt as predictor/weights/ (see README), "
                "or run the cv-planner / idm policies"
            ) from None
        model.checkpoint_sha256 = _shipped_sha256(kind)
        return model

    return load


def _shipped_sha256(kind: str) -> str | None:
    """sha256 of the shipped checkpoint file of `kind` (provenance)."""
    import hashlib

    try:
        from predictor.inference import shipped_paths

        path = shipped_paths(kind)[0]
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except (ImportError, OSError, ValueError):
        return None


def _load_cv() -> Any:
    from predictor.baselines import ConstantVelocityPredictor

    return ConstantVelocityPredictor()


_LOADERS: dict[str, Callable[[], Any]] = {
    "pioformer": _load_learned("pioformer"),
    "ctn": _load_learned("ctn"),
    "cv": _load_cv,
}


def build_predictor(kind: PredictorKind, hold_neighbours_still: bool = False) -> Any:
    """The TrajectoryPredictor of `kind`; with `hold_neighbours_still`, every agent but the ego
    forecast standing (StationaryNeighbours)."""
    if kind not in PREDICTOR_KINDS:
        raise ArgumentError(f"predictor {kind!r} is unknown; choose from {', '.join(PREDICTOR_KINDS)}")
    predictor = _LOADERS[kind]()
    return StationaryNeighbours(predictor) if hold_neighbours_still else predictor


def checkpoint_checksum(predictor: Any) -> str | None:
    """The predictor's checkpoint checksum if it exposes one (learned predictors), else None."""
    for attr in ("checkpoint_sha256", "checksum", "sha256"):
        value = getattr(predictor, attr, None)
        if value is None and hasattr(predictor, "base"):
            value = getattr(predictor.base, attr, None)
        if isinstance(value, str):
            return value
    return None
