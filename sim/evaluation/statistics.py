"""Tests and intervals for comparing closed-loop policies: pure functions, no I/O.

- `wilson_interval(k, n)`: the Wilson score interval of a rate k / n.
- `mcnemar_exact(b, c)`: two-sided exact McNemar test on the discordant pairs of a paired
  binary outcome (b: only the first policy had the event, c: only the second); under the
  null each discordant pair goes either way with probability 1/2, so
  p = min(1, 2 P(X <= min(b, c))), X ~ Binomial(b + c, 1/2); p = 1 with no discordant pair.
- `paired_bootstrap(a, b)`: percentile interval of mean(a - b) over seeds resampled with
  replacement (seeded), for continuous metrics.
- `bootstrap_ratio(num, den)`: the same for a ratio of paired means (e.g. headroom captured).
- `wilcoxon_p(diffs)`: two-sided Wilcoxon signed-rank p-value of paired differences (zeros dropped).
- `holm(pvalues)`: Holm's step-down adjusted p-values (family-wise error control).
- `verdict(...)`: *confirmed* / *met* / *missed* of an absolute target.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from scipy import stats

#: Two-sided confidence level of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples and the seed of their generator.
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0
MET, CONFIRMED, MISSED = "met", "confirmed", "missed"


def _z(confidence: float) -> float:
    return float(stats.norm.ppf(0.5 + confidence / 2.0))


def wilson_interval(k: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of k successes in n trials (n >= 1)."""
    if n < 1 or not 0 <= k <= n:
        raise ValueError(f"wilson_interval needs 0 <= k <= n and n >= 1, got k={k}, n={n}")
    z = _z(confidence)
    p = k / n
    denom = 1.0 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n * n)) / denom
    # The bounds bracket p exactly; clamp away rounding (0 and 1 are reachable).
    return float(min(p, max(0.0, centre - half))), float(max(p, min(1.0, centre + half)))


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value of b and c discordant pairs."""
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0, got b={b}, c={c}")
    n = b + c
    if n == 0:
        return 1.0
    return float(min(1.0, 2.0 * stats.binom.cdf(min(b, c), n, 0.5)))


def discordant_pairs(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int]:
    """(pairs where only a is True, pairs where only b is True)."""
    a, b = np.asarray(a, bool), np.asarray(b, bool)
    return int((a & ~b).sum()), int((~a & b).sum())


def wilcoxon_p(diffs: Sequence[float]) -> float:
    """Two-sided Wilcoxon signed-rank p-value; 1.0 when every difference is 0."""
    d = np.asarray(diffs, np.float64)
    d = d[d != 0.0]
    if d.size == 0:
        return 1.0
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


@dataclass(frozen=True)
class Interval:
    value: float
    low: float
    high: float


def _resample_index(n: int, resamples: int, seed: int) -> np.ndarray:
    """[resamples, n] indices drawn with replacement."""
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def _percentiles(samples: np.ndarray, confidence: float) -> tuple[float, float]:
    tail = 100.0 * (1.0 - confidence) / 2.0
    low, high = np.percentile(samples, [tail, 100.0 - tail])
    return float(low), float(high)


def paired_bootstrap(a: Sequence[float], b: Sequence[float], resamples: int = BOOTSTRAP_RESAMPLES,
                     seed: int = BOOTSTRAP_SEED, confidence: float = CONFIDENCE) -> Interval:
    """mean(a - b) with its percentile bootstrap interval; a[i], b[i] are one seed's pair."""
    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    if d.ndim != 1 or d.size == 0:
        raise ValueError(f"paired_bootstrap needs two equal-length non-empty sequences, got {len(a)} and {len(b)}")
    means = d[_resample_index(len(d), resamples, seed)].mean(axis=1)
    return Interval(float(d.mean()), *_percentiles(means, confidence))


def bootstrap_ratio(num: Callable[[np.ndarray], np.ndarray], den: Callable[[np.ndarray], np.ndarray], n: int,
                    resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED,
                    confidence: float = CONFIDENCE) -> tuple[Interval, Interval]:
    """(ratio num / den, den) with percentile intervals, over n paired seeds resampled together.

    `num` and `den` map an index array [R, n] to the statistic per resample [R] (and the
    identity index [1, n] to the point estimate). Resamples with den = 0 are dropped from the
    ratio's interval.
    """
    if n < 1:
        raise ValueError("bootstrap_ratio needs at least one paired seed")
    full = np.arange(n)[None]
    idx = _resample_index(n, resamples, seed)
    d_point, d_samples = float(den(full)[0]), den(idx)
    ok = d_samples != 0.0
    r_samples = num(idx)[ok] / d_samples[ok]
    ratio = float(num(full)[0] / d_point) if d_point != 0.0 else float("nan")
    r_low, r_high = _percentiles(r_samples, confidence) if r_samples.size else (float("nan"), float("nan"))
    return Interval(ratio, r_low, r_high), Interval(d_point, *_percentiles(d_samples, confidence))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm-adjusted p-values, in the input order: sorted ascending, p_(i) x (m - i), running max, capped at 1."""
    p = np.asarray(pvalues, np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, float(p[i]) * (m - rank)))
        adjusted[i] = running
    return adjusted.tolist()


def verdict(value: float | None, low: float | None, high: float | None, target: float, at_least: bool) -> str | None:
    """*confirmed* if the 95 % interval's far end meets the target too, *met* if only the point
    estimate does, else *missed*; None without an estimate. `at_least`: the target is a minimum."""
    if value is None or not np.isfinite(value):
        return None
    meets = (lambda x: x >= target) if at_least else (lambda x: x <= target)
    if not meets(value):
        return MISSED
    far = low if at_least else high
    return CONFIRMED if far is not None and np.isfinite(far) and meets(far) else MET
