"""Paired comparisons between policies, the headroom captured, and the targets' verdicts, over episode rows.

Rows are episode summaries (`scenario`, `policy`, `seed`, `level` and the metrics of
sim/evaluation/metrics.py, with `cls` from sim/evaluation/score.py). Every comparison pairs
episodes by sim.evaluation.aggregate.pairing_key (scenario and seed: within a scenario, by seed;
a level pools its scenarios' pairs), so each pair shares the traffic's initial state and random stream.

- Rates (`RATE_METRICS`): exact McNemar test on the discordant pairs; the difference of rates
  (a - b, in [-1, 1]) with a paired bootstrap interval.
- Continuous metrics (`CONTINUOUS_METRICS`): the mean paired difference with a paired bootstrap
  interval; p from the Wilcoxon signed-rank test.
- Primary comparisons (declared before the run, in the report): the experiment's primary policy
  against each of its opponents present, on `PRIMARY_METRICS`; their p-values are Holm-corrected
  per scenario (one family per scenario). Every other pair is reported uncorrected.
- Headroom captured by a policy: (floor - policy) / (floor - ceiling) for the collision rate and the
  progress (the experiment's floor and ceiling, e.g. cv-planner and oracle-planner), paired over the
  seeds all three ran, with a bootstrap interval; "n/a" (None) when the bootstrap interval of
  floor - ceiling includes 0 (the ceiling is not measurably better).
- Targets (the experiment file's, sim/evaluation/experiment_file.py): *confirmed* (the 95 %
  interval's far end meets the target), *met* (the point estimate does), or *missed*.
"""
from __future__ import annotations

from itertools import combinations
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from sim.evaluation import statistics as st
from sim.evaluation.aggregate import pairing_key, rate
from sim.evaluation.experiment_file import LEVELS, TARGET_METRICS, Experiment, Target

#: (metric, kind) of the primary comparisons.
PRIMARY_METRICS = (("at_fault_collision", "rate"), ("cls", "continuous"))
RATE_METRICS = ("ego_collision", "at_fault_collision")
CONTINUOUS_METRICS = ("cls", "progress_m", "min_ttc_s")
#: (metric, is a rate) of the headroom.
HEADROOM_METRICS = (("ego_collision", True), ("progress_m", False))


def paired_values(rows: Sequence[Mapping[str, Any]], policies: Sequence[str],
                  metric: str) -> tuple[list[Any], np.ndarray]:
    """(pair keys, values [n pairs, len(policies)]) over the pairs where every policy has a value."""
    by_policy = {p: {pairing_key(r): r.get(metric) for r in rows if r.get("policy") == p} for p in policies}
    keys = sorted(set.intersection(*(set(k for k, v in d.items() if v is not None) for d in by_policy.values())),
                  key=str) if policies else []
    values = np.array([[float(by_policy[p][k]) for p in policies] for k in keys], np.float64)
    return keys, values.reshape(len(keys), len(policies))


def compare_pair(rows: Sequence[Mapping[str, Any]], a: str, b: str, metric: str,
                 kind: str) -> dict[str, Any] | None:
    """a - b on one metric, paired by seed; None without a pair."""
    keys, v = paired_values(rows, (a, b), metric)
    if not keys:
        return None
    iv = st.paired_bootstrap(v[:, 0], v[:, 1])
    out: dict[str, Any] = {"policy": a, "versus": b, "metric": metric, "paired_seeds": len(keys),
                           "difference": iv.value, "low": iv.low, "high": iv.high}
    if kind == "rate":
        only_a, only_b = st.discordant_pairs(v[:, 0] > 0.5, v[:, 1] > 0.5)
        out.update(test="exact McNemar", discordant=[only_a, only_b], p=st.mcnemar_exact(only_a, only_b))
    else:
        out.update(test="Wilcoxon signed-rank", p=st.wilcoxon_p(v[:, 0] - v[:, 1]))
    return out


def every_pair(rows: Sequence[Mapping[str, Any]], policies: Sequence[str]) -> list[dict[str, Any]]:
    """Every pair of policies on every rate and continuous metric (uncorrected p)."""
    out = []
    for a, b in combinations(policies, 2):
        for metric, kind in [(m, "rate") for m in RATE_METRICS] + [(m, "continuous") for m in CONTINUOUS_METRICS]:
            c = compare_pair(rows, a, b, metric, kind)
            if c:
                out.append(c)
    return out


def primary_comparisons(rows: Sequence[Mapping[str, Any]], experiment: Experiment) -> list[dict[str, Any]]:
    """The primary comparisons of one scenario's rows, with Holm-adjusted p (`p_holm`) over the family."""
    present = {r.get("policy") for r in rows}
    if experiment.primary not in present:
        return []
    out = [c for b in experiment.opponents if b in present for metric, kind in PRIMARY_METRICS
           if (c := compare_pair(rows, experiment.primary, b, metric, kind)) is not None]
    for c, p in zip(out, st.holm([c["p"] for c in out])):
        c["p_holm"] = p
    return out


def headroom(rows: Sequence[Mapping[str, Any]], policy: str, experiment: Experiment) -> dict[str, Any] | None:
    """{metric: {value, low, high, cv_minus_oracle: {...}, paired_seeds}} of `policy` between the
    experiment's floor and ceiling (`cv_minus_oracle` is floor - ceiling); None without both."""
    floor, ceiling = experiment.floor, experiment.ceiling
    present = {r.get("policy") for r in rows}
    if not {floor, ceiling, policy} <= present or policy in (floor, ceiling):
        return None
    out: dict[str, Any] = {}
    for metric, is_rate in HEADROOM_METRICS:
        keys, v = paired_values(rows, (floor, policy, ceiling), metric)
        if not keys:
            out[metric] = None
            continue
        cv, pol, orc = v[:, 0], v[:, 1], v[:, 2]
        ratio, gap = st.bootstrap_ratio(lambda i: (cv[i] - pol[i]).mean(axis=1),
                                        lambda i: (cv[i] - orc[i]).mean(axis=1), len(keys))
        measurable = not (gap.low <= 0.0 <= gap.high)
        out[metric] = {
            "value": ratio.value if measurable else None, "low": ratio.low if measurable else None,
            "high": ratio.high if measurable else None, "paired_seeds": len(keys),
            "cv_minus_oracle": {"value": gap.value, "low": gap.low, "high": gap.high},
        }
    return out


def format_headroom(h: Mapping[str, Any] | None, ceiling: str) -> str:
    """One headroom entry as "value [low, high]"; n/a where the `ceiling` policy is not measurably better."""
    if not h:
        return "n/a"
    if h.get("value") is None:
        return f"n/a ({ceiling} not better)"
    return f"{h['value']:.0%} [{h['low']:.0%}, {h['high']:.0%}]"


def _pct(x: float) -> str:
    return f"{x:.1%}"


def _points(x: float) -> str:
    return f"{100 * x:+.1f}"


def _estimate(target: Target, group: Sequence[Mapping[str, Any]], policy: str,
              experiment: Experiment) -> tuple[Any, Any, Any, Callable[[float], str]] | None:
    """(value, low, high, format) of `policy` on one target over one group's rows; None without one."""
    metric = TARGET_METRICS[target.metric]
    if metric.kind == "rate":
        e = rate(r.get(metric.field) for r in group if r.get("policy") == policy)
        return e.value, e.low, e.high, _pct
    if metric.kind == "paired_difference":
        kind = "continuous" if metric.field in CONTINUOUS_METRICS else "rate"
        c = compare_pair(group, policy, str(target.versus), metric.field, kind)
        return (c["difference"], c["low"], c["high"], _points) if c else None
    e = (headroom(group, policy, experiment) or {}).get(metric.field)
    return (e["value"], e["low"], e["high"], _pct) if e and e.get("value") is not None else None


def target_verdicts(rows: Sequence[Mapping[str, Any]], scenarios: Sequence[str], experiment: Experiment,
                    policy: str | None = None) -> list[dict[str, Any]]:
    """Each of the experiment's targets of `policy` (default: its primary) in each scene of
    `scenarios` the policy ran, then in each interaction level: scenario (or "<level> level"),
    target, value, interval, verdict (confirmed / met / missed), missed by."""
    policy = policy or experiment.primary
    out: list[dict[str, Any]] = []
    groups = [(s, s, [r for r in rows if r.get("scenario") == s]) for s in scenarios
              if any(r.get("scenario") == s and r.get("policy") == policy for r in rows)]
    groups += [(level, f"{level} level", [r for r in rows if r.get("level") == level]) for level in LEVELS]
    for group_name, title, group in groups:
        scope = "scene" if title == group_name else "level"
        for target in experiment.targets:
            if target.scope != scope or not target.applies_to(group_name):
                continue
            estimate = _estimate(target, group, policy, experiment)
            if estimate is None:
                continue
            value, low, high, fmt = estimate
            goal = target.threshold_for(group_name)
            v = st.verdict(value, low, high, goal, target.at_least)
            if v is None:
                continue
            interval = "" if low is None or high is None else f"[{fmt(low)}, {fmt(high)}]"
            miss = f"{100 * (value - goal):+.1f} points" if v == st.MISSED else None
            out.append({"scenario": title, "target": target.describe(TARGET_METRICS, group_name),
                        "value": fmt(value), "interval": interval, "verdict": v, "miss": miss})
    return out
