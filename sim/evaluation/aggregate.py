"""Statistics over episode summaries: group, 95 % intervals, paired differences to a baseline.

An episode summary is the flat dict of `sim.evaluation.metrics.episode_metrics` plus `scenario`,
`policy`, `seed` and `level`. Missing values (None) are counted, never averaged in.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np
from scipy import stats

from sim.evaluation.collisions import COLLISION_LINES
from sim.evaluation.metrics import COMFORT_FROM_SPEED
from sim.rules.collisions import COLLISION_TYPES
from sim.rules.comfort import COMFORT_CHECKS
from sim.evaluation.statistics import CONFIDENCE, paired_bootstrap, wilson_interval


@dataclass(frozen=True)
class Estimate:
    """A mean (or rate) with its 95 % interval over `n` episodes; `missing` had no value."""

    value: float | None
    low: float | None
    high: float | None
    n: int
    missing: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The estimate as plain JSON values (summary.json, comparison.json)."""
        return {"value": self.value, "low": self.low, "high": self.high, "n": self.n, "missing": self.missing}

    def format(self, fmt: str = "{:.2f}", scale: float = 1.0, suffix: str = "") -> str:
        if self.value is None:
            return f"n/a ({self.missing} missing)" if self.missing else "n/a"
        text = fmt.format(self.value * scale) + suffix
        if self.low is not None and self.high is not None and self.n > 1:
            text += f" [{fmt.format(self.low * scale)}, {fmt.format(self.high * scale)}]"
        if self.missing:
            text += f" ({self.missing} n/a)"
        return text


def rate(values: Iterable[Any]) -> Estimate:
    """Fraction of True among booleans with a Wilson score interval; None entries are missing."""
    vals = list(values)
    known = [bool(v) for v in vals if v is not None]
    missing = len(vals) - len(known)
    n = len(known)
    if n == 0:
        return Estimate(None, None, None, 0, missing)
    p = sum(known) / n
    low, high = wilson_interval(sum(known), n, CONFIDENCE)
    return Estimate(p, low, high, n, missing)


def mean(values: Iterable[Any]) -> Estimate:
    """Mean with a Student-t interval; None (and non-finite) entries are missing."""
    vals = list(values)
    known = np.array([float(v) for v in vals if v is not None and np.isfinite(float(v))], dtype=np.float64)
    missing = len(vals) - len(known)
    n = len(known)
    if n == 0:
        return Estimate(None, None, None, 0, missing)
    m = float(known.mean())
    if n == 1:
        return Estimate(m, None, None, 1, missing)
    half = float(stats.t.ppf(0.5 + CONFIDENCE / 2.0, n - 1) * known.std(ddof=1) / np.sqrt(n))
    return Estimate(m, m - half, m + half, n, missing)


def bootstrap_mean(values: Iterable[Any]) -> Estimate:
    """Mean with a seeded percentile bootstrap interval (for bounded, lumpy scores such as CLS)."""
    vals = list(values)
    known = [float(v) for v in vals if v is not None and np.isfinite(float(v))]
    missing = len(vals) - len(known)
    if not known:
        return Estimate(None, None, None, 0, missing)
    if len(known) == 1:
        return Estimate(known[0], None, None, 1, missing)
    iv = paired_bootstrap(known, [0.0] * len(known))
    return Estimate(iv.value, iv.low, iv.high, len(known), missing)


#: Row flag of an episode whose ego crashed before the takeover, while highway-env's IDM still drove it.
WARMUP_CRASH = "ego_collision_in_warmup"


def judged_episodes(rows: Iterable[Mapping[str, Any]]) -> tuple[list[Mapping[str, Any]], list[Mapping[str, Any]]]:
    """(episodes the policy is judged on, void episodes). An episode whose ego crashed during the
    warm-up never reached the policy: counting it as collision-free would dilute every rate, so it
    is left out of every metric and comparison and counted instead. The warm-up is the same for
    every policy on a seed, so a void seed is void for all of them."""
    judged: list[Mapping[str, Any]] = []
    void: list[Mapping[str, Any]] = []
    for r in rows:
        (void if r.get(WARMUP_CRASH) else judged).append(r)
    return judged, void


def void_counts(void: Iterable[Mapping[str, Any]]) -> dict[str, int]:
    """Void episodes per scenario."""
    return dict(Counter(str(r.get("scenario")) for r in void))


def group_by(rows: Iterable[Mapping[str, Any]], *keys: str) -> dict[tuple, list[Mapping[str, Any]]]:
    out: dict[tuple, list[Mapping[str, Any]]] = {}
    for row in rows:
        out.setdefault(tuple(row.get(k) for k in keys), []).append(row)
    return out


@dataclass(frozen=True)
class Column:
    """One table column: a title, how to estimate it from a group's rows, how to print it."""

    title: str
    estimate: Callable[[Sequence[Mapping[str, Any]]], Estimate]
    fmt: str = "{:.2f}"
    scale: float = 1.0
    suffix: str = ""

    def cell(self, rows: Sequence[Mapping[str, Any]]) -> str:
        return self.estimate(rows).format(self.fmt, self.scale, self.suffix)


def _field_rate(key: str) -> Callable[[Sequence[Mapping[str, Any]]], Estimate]:
    return lambda rows: rate(r.get(key) for r in rows)


def _field_mean(key: str) -> Callable[[Sequence[Mapping[str, Any]]], Estimate]:
    return lambda rows: mean(r.get(key) for r in rows)


#: The columns of every per-scenario / per-level table (summary.json, comparison.json, report).
SUMMARY_COLUMNS: tuple[Column, ...] = (
    Column("collision rate", _field_rate("ego_collision"), "{:.0f}", 100.0, " %"),
    Column("at-fault collisions", _field_rate("at_fault_collision"), "{:.0f}", 100.0, " %"),
    Column("CLS", lambda rows: bootstrap_mean(r.get("cls") for r in rows), "{:.0f}", 100.0),
    Column("collision delta-v [m/s]", _field_mean("collision_delta_v_mps"), "{:.1f}"),
    Column("drivable area", _field_rate("drivable_area_ok"), "{:.0f}", 100.0, " %"),
    Column("off-road", _field_rate("offroad"), "{:.0f}", 100.0, " %"),
    Column("comfort pass", _field_rate("comfortable"), "{:.0f}", 100.0, " %"),
    Column("TTC > 0.95 s", _field_rate("ttc_ok"), "{:.0f}", 100.0, " %"),
    Column("min TTC [s]", _field_mean("min_ttc_s")),
    Column("progress [m]", _field_mean("progress_m"), "{:.1f}"),
    Column("mean speed [m/s]", _field_mean("mean_speed_mps"), "{:.1f}"),
    Column("route completed", _field_rate("route_completed"), "{:.0f}", 100.0, " %"),
    Column("pred minADE [m]", _field_mean("pred_min_ade_m")),
    Column("pred minFDE [m]", _field_mean("pred_min_fde_m")),
    Column("predict [ms/step]", _field_mean("time_predict_mean_ms"), "{:.1f}"),
    Column("plan [ms/step]", _field_mean("time_plan_mean_ms"), "{:.1f}"),
    Column("fallbacks/episode", _field_mean("planner_fallbacks"), "{:.1f}"),
    Column("tree covered p", _field_mean("contingency_covered_mean"), "{:.2f}"),
    Column("tree fallbacks/episode", _field_mean("contingency_robust_fallbacks"), "{:.1f}"),
    Column("background crashes/episode", _field_mean("background_crash_events"), "{:.1f}"),
    Column("speed clamps/episode", _field_mean("speed_clamps"), "{:.1f}"),
)


def collision_type_counts(rows: Sequence[Mapping[str, Any]], key: str = "collision_types") -> dict[str, int]:
    """Collisions of every type over the rows (an episode can have several); `key` names the rows' list of types."""
    counts = {t: 0 for t in COLLISION_TYPES}
    for r in rows:
        for t in r.get(key) or []:
            counts[t] = counts.get(t, 0) + 1
    return counts


def collision_line_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Collisions on each report line (sim/evaluation/collisions.COLLISION_LINES: STOPPED_EGO split
    into stops in a junction and elsewhere) over the rows; rows scored without lines count by type."""
    counts = {t: 0 for t in COLLISION_LINES}
    for r in rows:
        lines = r.get("collision_lines")
        for t in (lines if lines is not None else r.get("collision_types")) or []:
            counts[t] = counts.get(t, 0) + 1
    return counts


def comfort_failure_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """Episodes failing each of the six comfort checks (sim/evaluation/metrics.py COMFORT_CHECKS)."""
    return {c: sum(1 for r in rows if r.get(f"comfort_{c}_ok") is False) for c in COMFORT_CHECKS}


def cell_entry(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One cell (a group of episodes) as JSON: every column's estimate, counts by collision type and comfort check."""
    entry: dict[str, Any] = {"episodes": len(rows)}
    for col in SUMMARY_COLUMNS:
        entry[col.title] = col.estimate(rows).as_dict()
    entry["collisions by type"] = collision_type_counts(rows)
    entry["collisions by line"] = collision_line_counts(rows)
    entry["at-fault collisions by type"] = collision_type_counts(rows, "at_fault_collision_types")
    entry["comfort failures by check"] = comfort_failure_counts(rows)
    entry["CLS progress reference"] = sorted({str(r["cls_reference"]) for r in rows if r.get("cls_reference")})
    # What comfort was filtered from; rows scored before the source was named filtered the speed derivative.
    entry["comfort source"] = sorted({str(r.get("comfort_source") or COMFORT_FROM_SPEED) for r in rows
                                      if r.get("comfortable") is not None})
    return entry


@dataclass(frozen=True)
class PairedDifference:
    """Mean of (policy - baseline) over seeds both ran, with a 95 % t interval."""

    metric: str
    estimate: Estimate


#: Metrics compared to the baseline, paired by seed: (key, is boolean).
PAIRED_METRICS: tuple[tuple[str, bool], ...] = (
    ("ego_collision", True),
    ("offroad", True),
    ("comfortable", True),
    ("progress_m", False),
    ("mean_speed_mps", False),
    ("min_ttc_s", False),
)


def pairing_key(row: Mapping[str, Any]) -> tuple:
    """What pairs two policies' episodes: the same scenario and seed (one seed is one episode
    per scenario, so groups spanning scenarios, e.g. an interaction level, pair within each)."""
    return (row.get("scenario"), row["seed"])


def paired_differences(
    rows: Sequence[Mapping[str, Any]], policy: str, baseline: str, metrics: Sequence[tuple[str, bool]] = PAIRED_METRICS
) -> list[PairedDifference]:
    """Per metric, the mean difference policy - baseline over the episodes both have (`pairing_key`)."""
    by_seed = {p: {pairing_key(r): r for r in rows if r.get("policy") == p} for p in (policy, baseline)}
    seeds = sorted(set(by_seed[policy]) & set(by_seed[baseline]))
    out = []
    for key, boolean in metrics:
        diffs: list[float | None] = []
        for s in seeds:
            a, b = by_seed[policy][s].get(key), by_seed[baseline][s].get(key)
            if a is None or b is None:
                diffs.append(None)
            else:
                diffs.append(float(a) - float(b) if not boolean else float(bool(a)) - float(bool(b)))
        est = mean(diffs)
        if boolean and est.low is not None:  # a difference of rates lies in [-1, 1]
            est = Estimate(est.value, max(-1.0, est.low), min(1.0, est.high), est.n, est.missing)
        out.append(PairedDifference(key, est))
    return out
