"""Argoverse motion-forecasting metrics, plain functions over arrays.

Per agent: probabilities renormalised over the K modes; best mode = smallest final
displacement (at the last valid step); minFDE = its FDE; minADE = THAT SAME mode's ADE
(not the minimum ADE over modes); MR = minFDE > MISS_THRESHOLD; brier-minFDE =
minFDE + (1 - p_best)^2. Two diagnostics of the mode probabilities beside them: p_best
(the probability given to the best mode) and top1_is_best (whether the most probable mode
is the best one), which the brier term alone does not separate; and the training loss's
view of them: the entropy of HiVT's soft target softmax_k(-ADE_k) and the cross-entropy of
the probabilities against it (their gap is what the classification losses can still learn).
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

#: [m] miss threshold of the Argoverse miss rate.
MISS_THRESHOLD = 2.0


def per_agent_metrics(traj: np.ndarray, probs: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict[str, np.ndarray]:
    """traj [N, K, T, 2], probs [N, K], gt [N, T, 2], valid [N, T] bool -> per-agent arrays [N].

    Every agent needs at least one valid step; non-finite predictions at valid steps or
    non-finite / non-positive probability sums raise ValueError rather than reach a report.
    """
    traj, probs = np.asarray(traj, np.float64), np.asarray(probs, np.float64)
    gt, valid = np.asarray(gt, np.float64), np.asarray(valid, bool)
    n, k, t, _ = traj.shape
    if probs.shape != (n, k) or gt.shape != (n, t, 2) or valid.shape != (n, t):
        raise ValueError(f"shapes disagree: traj {traj.shape}, probs {probs.shape}, gt {gt.shape}, valid {valid.shape}")
    if not valid.any(1).all():
        raise ValueError(f"agent {int(np.argmin(valid.any(1)))} has no valid ground-truth step")
    if not np.isfinite(traj[np.broadcast_to(valid[:, None], (n, k, t))]).all():
        raise ValueError("predicted trajectories contain NaN/inf at valid steps")
    total = probs.sum(1, keepdims=True)
    if not (np.isfinite(probs).all() and (probs >= 0).all() and (total > 0).all()):
        raise ValueError("mode probabilities must be finite, non-negative and not all zero")
    probs = probs / total
    err = np.linalg.norm(traj - gt[:, None], axis=-1)  # [N, K, T]
    last = t - 1 - np.argmax(valid[:, ::-1], axis=1)  # [N] last valid step
    fde = err[np.arange(n), :, last]  # [N, K]
    ade = (err * valid[:, None]).sum(-1) / valid.sum(1)[:, None]  # [N, K]
    best = np.argmin(fde, axis=1)
    rows = np.arange(n)
    min_fde = fde[rows, best]
    logits = -ade - np.max(-ade, axis=1, keepdims=True)
    target = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)  # softmax_k(-ADE_k), as losses.py
    log_probs = np.log(np.maximum(probs, 1e-12))
    return {
        "minADE": ade[rows, best],
        "minFDE": min_fde,
        "MR": (min_fde > MISS_THRESHOLD).astype(np.float64),
        "brier_minFDE": min_fde + (1.0 - probs[rows, best]) ** 2,
        "p_best": probs[rows, best],
        "top1_is_best": (np.argmax(probs, axis=1) == best).astype(np.float64),
        "soft_target_entropy": -(target * np.log(np.maximum(target, 1e-300))).sum(1),
        "soft_cross_entropy": -(target * log_probs).sum(1),
        "best_mode": best,
    }


def summarise(per_agent: Mapping[str, np.ndarray], k: int) -> dict[str, float | None]:
    """Means of the per-agent metrics, named with the mode count (minADE6 ...), and the count.

    An empty group has count 0 and None for every metric (never a silent NaN)."""
    count = int(len(per_agent["minFDE"]))
    out: dict[str, float | None] = {"count": count}
    for name in ("minADE", "minFDE", "MR", "brier_minFDE", "p_best", "top1_is_best", "soft_target_entropy",
                 "soft_cross_entropy"):
        out[f"{name}{k}"] = float(np.mean(per_agent[name])) if count else None
    return out


def grouped_metrics(per_agent: Mapping[str, np.ndarray], levels: np.ndarray, k: int,
                    level_names: Sequence[str]) -> dict[str, dict]:
    """{"overall": {...}, "by_level": {name: {...}}} from per-agent metrics and labels [N]."""
    levels = np.asarray(levels)
    by_level = {}
    for code, name in enumerate(level_names):
        sel = levels == code
        by_level[name] = summarise({key: v[sel] for key, v in per_agent.items()}, k)
    return {"overall": summarise(per_agent, k), "by_level": by_level}
