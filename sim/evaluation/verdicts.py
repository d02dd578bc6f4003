"""Paired comparisons between policies, the headroom captured, and the targets' verdicts, over episode rows.

Rows are episode summaries (`scenario`, `policy`, `seed`, `level` and the metrics of
sim/evaluation/metrics.py, with `cls` from sim/evaluation/score.py). Every comparison pairs
episodes by sim.evaluation.aggregate.pairing_key (scenario and seed: within a scenario, by seed;
a level pools its scenarios' pairs), so each pair shares the traffic's initial state and random stream.

- Rates (`RATE_METRICS`): exact McNemar test on the discordant pairs; the difference of rates
  (a - b, in [-1, 1]) with a paired bootstrap interval.
- Continuous metrics (`CONTINUOUS_METRICS`): the mean paired difference with a paired bootstrap
  interval; p from the Wilcoxon signed-rank test.
- Primary comparisons (declared before the run, in the report): `PRIMARY_POLICY` against each of
  `PRIMARY_OPPONENTS` present, on `PRIMARY_METRICS`; their p-values are Holm-corrected per
  scenario (one family per scenario). Every other pair is reported uncorrected.
- Headroom captured by a policy: (cv - policy) / (cv - oracle) for the collision rate and the
  progress, paired over the seeds all three ran, with a bootstrap interval; "n/a" (None) when
  the bootstrap interval of cv - oracle includes 0 (the oracle is not measurably better).
- Targets of `PRIMARY_POLICY`: *confirmed* (the 95 % interval's far end meets the target), *met*
  (the point estimate does), or *missed*.
"""
from __future__ import annotations

from itertools import combinations
from typing import Any, Mapping, Sequence

import numpy as np

from sim.evaluation import statistics as st
from sim.evaluation.aggregate import group_by, pairing_key, rate

PRIMARY_POLICY = "pioformer-planner"
PRIMARY_OPPONENTS = ("ctn-planner", "cv-planner", "pdm-closed")
#: (metric, kind) of the primary comparisons.
PRIMARY_METRICS = (("at_fault_collision", "rate"), ("cls", "continuous"))
RATE_METRICS = ("ego_collision", "at_fault_collision")
CONTINUOUS_METRICS = ("cls", "progress_m", "min_ttc_s")
CV_POLICY = "cv-planner"
ORACLE_POLICY = "oracle-planner"
#: (metric, is a rate) of the headroom.
HEADROOM_METRICS = (("ego_collision", True), ("progress_m", False))
#: Targets of the primary policy.
ZERO_AT_FAULT_SCENARIOS = ("highway", "merge")
LOW_AT_FAULT_SCENARIOS = ("intersection", "roundabout")
LOW_AT_FAULT_RATE = 0.02
COMFORT_TARGET = 0.95
HEADROOM_TARGET = 0.5
HEADROOM_TARGET_LEVEL = "strong"
CLS_REFERENCE = "pdm-closed"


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


def primary_comparisons(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """The primary comparisons of one scenario's rows, with Holm-adjusted p (`p_holm`) over the family."""
    present = {r.get("policy") for r in rows}
    if PRIMARY_POLICY not in present:
        return []
    out = [c for b in PRIMARY_OPPONENTS if b in present for metric, kind in PRIMARY_METRICS
           if (c := compare_pair(rows, PRIMARY_POLICY, b, metric, kind)) is not None]
    for c, p in zip(out, st.holm([c["p"] for c in out])):
        c["p_holm"] = p
    return out


def headroom(rows: Sequence[Mapping[str, Any]], policy: str) -> dict[str, Any] | None:
    """{metric: {value, low, high, cv_minus_oracle: {...}, paired_seeds}} of `policy`; None without cv and oracle."""
    present = {r.get("policy") for r in rows}
    if not {CV_POLICY, ORACLE_POLICY, policy} <= present or policy in (CV_POLICY, ORACLE_POLICY):
        return None
    out: dict[str, Any] = {}
    for metric, is_rate in HEADROOM_METRICS:
        keys, v = paired_values(rows, (CV_POLICY, policy, ORACLE_POLICY), metric)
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


def format_headroom(h: Mapping[str, Any] | None) -> str:
    if not h:
        return "n/a"
    if h.get("value") is None:
        return "n/a (oracle not better)"
    return f"{h['value']:.0%} [{h['low']:.0%}, {h['high']:.0%}]"


def target_verdicts(rows: Sequence[Mapping[str, Any]], scenarios: Sequence[str], policy: str = PRIMARY_POLICY
                    ) -> list[dict[str, Any]]:
    """Each target of `policy`: scenario, target, value, interval, verdict (confirmed / met / missed), missed by."""
    out: list[dict[str, Any]] = []
    groups = group_by(rows, "scenario", "policy")

    def pct(x: float) -> str:
        return f"{x:.1%}"

    def cls_points(x: float) -> str:
        return f"{100 * x:+.1f}"

    def add(scenario, target, value, low, high, goal, at_least, fmt=pct):
        v = st.verdict(value, low, high, goal, at_least)
        if v is None:
            return
        interval = "" if low is None or high is None else f"[{fmt(low)}, {fmt(high)}]"
        miss = f"{100 * (value - goal):+.1f} points" if v == st.MISSED else None
        out.append({"scenario": scenario, "target": target, "value": fmt(value), "interval": interval,
                    "verdict": v, "miss": miss})

    for scenario in scenarios:
        main = groups.get((scenario, policy))
        if not main:
            continue
        at_fault = rate(r.get("at_fault_collision") for r in main)
        if scenario in ZERO_AT_FAULT_SCENARIOS:
            add(scenario, "0 at-fault collisions", at_fault.value, at_fault.low, at_fault.high, 0.0, False)
        if scenario in LOW_AT_FAULT_SCENARIOS:
            add(scenario, f"at-fault collisions <= {LOW_AT_FAULT_RATE:.0%}", at_fault.value, at_fault.low,
                at_fault.high, LOW_AT_FAULT_RATE, False)
        comfort = rate(r.get("comfortable") for r in main)
        add(scenario, f"comfort >= {COMFORT_TARGET:.0%}", comfort.value, comfort.low, comfort.high,
            COMFORT_TARGET, True)
        scen_rows = [r for r in rows if r.get("scenario") == scenario]
        c = compare_pair(scen_rows, policy, CLS_REFERENCE, "cls", "continuous")
        if c:
            add(scenario, f"CLS >= {CLS_REFERENCE}'s (paired difference)", c["difference"], c["low"], c["high"],
                0.0, True, cls_points)
    level_rows = [r for r in rows if r.get("level") == HEADROOM_TARGET_LEVEL]
    h = headroom(level_rows, policy)
    for metric, _ in HEADROOM_METRICS:
        e = (h or {}).get(metric)
        if e and e.get("value") is not None:
            add(f"{HEADROOM_TARGET_LEVEL} level", f"headroom captured ({metric}) >= {HEADROOM_TARGET:.0%}",
                e["value"], e["low"], e["high"], HEADROOM_TARGET, True)
    return out
