"""Calibration of the mode probabilities: do they mean what they say?

The event scored is "this mode is the best one", the best mode being the one with the
smallest final displacement error (as minFDE, predictor/metrics.py). Per agent, over its K
modes with probabilities p [N, K] and its best mode k* [N]:

- ECE: the top mode's probability max_k p_k against whether the top mode is k*, in
  ECE_BINS bins of equal mass (agents sorted by that probability and split into groups of
  equal size, within one): sum_b (n_b / N) |accuracy_b - mean confidence_b|;
- Brier score: sum_k (p_k - 1[k = k*])^2, the multi-class Brier score against the one-hot of
  the best mode (0 is perfect, 2 the worst);
- endpoint NLL: -log sum_k p_k prod_d Laplace(y_d | mu_kd, b_kd) at the last future step,
  d = the two coordinates of the agent's local frame (x along its heading, y its left normal),
  mu the predicted endpoint and b the decoder's predicted Laplace scales there (the refined
  trajectories of stage 3 take their proposals' scales); [nats], lower is better;
- p_best6 (p_k*), top-1 accuracy (argmax_k p_k = k*), mean max p, and entropy -sum_k p_k ln p_k.

Temperature scaling (Guo et al., 2017): probabilities softmax(logits / T) with one T fitted on
validation data by minimising the mean NLL of the best mode, -ln softmax(logits / T)_k*
(`fit_temperature`); it never changes which mode is on top.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

#: Equal-mass bins of the expected calibration error and the reliability diagram.
ECE_BINS = 15
#: Temperature search interval [T_min, T_max] of `fit_temperature`.
TEMPERATURE_BOUNDS = (0.05, 20.0)
#: Golden-section search stops when the interval in ln T is narrower than this.
TEMPERATURE_LOG_TOLERANCE = 1e-5
#: The mixture density the endpoint NLL uses (recorded in the evaluation JSON).
ENDPOINT_DENSITY = ("Laplace mixture at the last future step: mode probabilities x the product of two independent "
                    "Laplace densities in the agent's local frame, the predicted endpoint as location and the "
                    "decoder's predicted scales (the proposals' scales for stage-3 refined trajectories)")
GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def log_softmax(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """ln softmax(logits / T) over the last axis; logits [N, K] (-inf allowed where a mode has p = 0)."""
    z = np.asarray(logits, np.float64) / temperature
    top = np.max(z, axis=-1, keepdims=True)
    shifted = z - top
    return shifted - np.log(np.exp(shifted).sum(-1, keepdims=True))


def softmax(logits: np.ndarray, temperature: float = 1.0) -> np.ndarray:
    """softmax(logits / T) [N, K]."""
    return np.exp(log_softmax(logits, temperature))


def best_mode_by_fde(traj: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """traj [N, K, T, 2], gt [N, T, 2] (every step observed) -> [N] index of the mode with the smallest FDE."""
    fde = np.linalg.norm(np.asarray(traj, np.float64)[:, :, -1] - np.asarray(gt, np.float64)[:, None, -1], axis=-1)
    return np.argmin(fde, axis=1)


@dataclass
class Reliability:
    """Equal-mass bins of the top mode's probability: per bin its mean, the share of agents whose
    top mode is the best one, and the number of agents. Each [B]."""

    confidence: np.ndarray
    accuracy: np.ndarray
    count: np.ndarray

    def ece(self) -> float:
        """sum_b (n_b / N) |accuracy_b - confidence_b|."""
        return float((self.count * np.abs(self.accuracy - self.confidence)).sum() / self.count.sum())

    def to_dict(self) -> dict[str, list]:
        return {"confidence": self.confidence.tolist(), "accuracy": self.accuracy.tolist(),
                "count": self.count.astype(int).tolist()}


def reliability_bins(confidence: np.ndarray, correct: np.ndarray, bins: int = ECE_BINS) -> Reliability:
    """confidence [N], correct [N] bool -> min(bins, N) equal-mass bins (sorted by confidence; sizes
    differ by at most one, the larger ones first)."""
    confidence = np.asarray(confidence, np.float64)
    correct = np.asarray(correct, np.float64)
    if confidence.size == 0:
        raise ValueError("reliability bins need at least one agent")
    order = np.argsort(confidence, kind="stable")
    groups = np.array_split(order, min(bins, confidence.size))
    return Reliability(confidence=np.array([confidence[g].mean() for g in groups]),
                       accuracy=np.array([correct[g].mean() for g in groups]),
                       count=np.array([g.size for g in groups], np.float64))


def brier_scores(probs: np.ndarray, best: np.ndarray) -> np.ndarray:
    """probs [N, K], best [N] -> [N]: sum_k (p_k - 1[k = best])^2."""
    onehot = np.zeros_like(probs, dtype=np.float64)
    onehot[np.arange(len(best)), best] = 1.0
    return ((np.asarray(probs, np.float64) - onehot) ** 2).sum(1)


def endpoint_mixture_nll(log_probs: np.ndarray, end: np.ndarray, scale: np.ndarray, gt_end: np.ndarray) -> np.ndarray:
    """log_probs [N, K], end [N, K, 2] predicted endpoints, scale [N, K, 2] their Laplace scales,
    gt_end [N, 2] -> [N]: -ln sum_k p_k prod_d exp(-|y_d - mu_kd| / b_kd) / (2 b_kd)."""
    end, scale, gt_end = (np.asarray(a, np.float64) for a in (end, scale, gt_end))
    log_density = -(np.log(2.0 * scale) + np.abs(gt_end[:, None] - end) / scale).sum(-1)  # [N, K]
    joint = np.asarray(log_probs, np.float64) + log_density
    top = np.max(joint, axis=1, keepdims=True)
    return -(top[:, 0] + np.log(np.exp(joint - top).sum(1)))


def entropies(probs: np.ndarray) -> np.ndarray:
    """probs [N, K] -> [N]: -sum_k p_k ln p_k (0 ln 0 = 0)."""
    p = np.asarray(probs, np.float64)
    return -np.where(p > 0, p * np.log(np.where(p > 0, p, 1.0)), 0.0).sum(1)


CALIBRATION_KEYS = ("ECE", "brier", "endpoint_nll", "p_best6", "top1_accuracy", "mean_max_p", "entropy")


def calibration_metrics(log_probs: np.ndarray, best: np.ndarray, endpoint: tuple[np.ndarray, ...] | None = None,
                        bins: int = ECE_BINS) -> dict[str, Any]:
    """The metrics of the module docstring for one group of agents: log_probs [N, K], best [N];
    endpoint (end [N, K, 2], scale [N, K, 2], gt_end [N, 2]) or None (no scales: endpoint_nll None).
    An empty group has count 0 and None everywhere."""
    n = len(best)
    out: dict[str, Any] = {"count": int(n)}
    if n == 0:
        return {**out, **{k: None for k in CALIBRATION_KEYS}, "reliability": None}
    probs = np.exp(np.asarray(log_probs, np.float64))
    rows = np.arange(n)
    top = np.argmax(probs, axis=1)
    rel = reliability_bins(probs[rows, top], top == best, bins)
    out.update({
        "ECE": rel.ece(),
        "brier": float(brier_scores(probs, best).mean()),
        "endpoint_nll": None if endpoint is None else float(endpoint_mixture_nll(log_probs, *endpoint).mean()),
        "p_best6": float(probs[rows, best].mean()),
        "top1_accuracy": float((top == best).mean()),
        "mean_max_p": float(probs[rows, top].mean()),
        "entropy": float(entropies(probs).mean()),
        "reliability": rel.to_dict(),
    })
    return out


def grouped_calibration(log_probs: np.ndarray, best: np.ndarray, levels: np.ndarray, level_names: Sequence[str],
                        endpoint: tuple[np.ndarray, ...] | None = None) -> dict[str, Any]:
    """{"overall": ..., "by_level": {name: ...}} of `calibration_metrics`; levels [N] codes into level_names."""
    levels = np.asarray(levels)
    by_level = {}
    for code, name in enumerate(level_names):
        sel = levels == code
        by_level[name] = calibration_metrics(log_probs[sel], best[sel],
                                             None if endpoint is None else tuple(a[sel] for a in endpoint))
    return {"overall": calibration_metrics(log_probs, best, endpoint), "by_level": by_level}


def best_mode_nll(logits: np.ndarray, best: np.ndarray, temperature: float = 1.0) -> float:
    """Mean over agents of -ln softmax(logits / T)_best; logits [N, K], best [N]."""
    return float(-log_softmax(logits, temperature)[np.arange(len(best)), best].mean())


def fit_temperature(logits: np.ndarray, best: np.ndarray, bounds: tuple[float, float] = TEMPERATURE_BOUNDS,
                    tolerance: float = TEMPERATURE_LOG_TOLERANCE) -> float:
    """The T in `bounds` minimising `best_mode_nll`: golden-section search over ln T (the NLL is
    convex in 1 / T, so unimodal in ln T). logits [N, K] with N >= 1, best [N]."""
    if len(best) == 0:
        raise ValueError("fitting a temperature needs at least one agent")
    lo, hi = math.log(bounds[0]), math.log(bounds[1])
    cost = lambda log_t: best_mode_nll(logits, best, math.exp(log_t))  # noqa: E731
    a, b = hi - GOLDEN * (hi - lo), lo + GOLDEN * (hi - lo)
    fa, fb = cost(a), cost(b)
    while hi - lo > tolerance:
        if fa <= fb:
            hi, b, fb = b, a, fa
            a = hi - GOLDEN * (hi - lo)
            fa = cost(a)
        else:
            lo, a, fa = a, b, fb
            b = lo + GOLDEN * (hi - lo)
            fb = cost(b)
    return float(math.exp(0.5 * (lo + hi)))


def write_reliability_diagram(path: Any, curves: dict[str, dict[str, list]], title: str) -> None:
    """A PNG (matplotlib, Agg backend) of accuracy against confidence per equal-mass bin, one line
    per curve (label -> `Reliability.to_dict()`), the diagonal as perfect calibration; atomic."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from atomic_io import write_atomic

    fig = Figure(figsize=(4.8, 4.8), dpi=100)
    FigureCanvasAgg(fig)  # the Agg renderer for this figure only (no global backend switch)
    ax = fig.add_subplot(1, 1, 1)
    ax.plot([0.0, 1.0], [0.0, 1.0], color="0.6", linestyle="--", linewidth=1.0, label="perfectly calibrated")
    for label, rel in curves.items():
        ax.plot(rel["confidence"], rel["accuracy"], marker="o", markersize=3.5, linewidth=1.2, label=label)
    ax.set(xlim=(0.0, 1.0), ylim=(0.0, 1.0), xlabel="top-mode probability (bin mean)",
           ylabel="share of agents whose top mode is the best", title=title)
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png"))
