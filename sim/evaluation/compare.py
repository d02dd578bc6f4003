"""Policies compared on a scenario x policy x seed grid (`pioformer compare`, sim/cli/compare.py):
grouped by scenario and interaction level, with every policy's difference to `idm` paired by
seed (95 % intervals), as comparison.json's content and as printed text.
"""
from __future__ import annotations

from typing import Any, Sequence

from sim.evaluation.aggregate import SUMMARY_COLUMNS, group_by, paired_differences
from sim.evaluation.report import LEVEL_ORDER

BASELINE = "idm"
#: Printed per group: (metric key, title, is a rate).
PRINTED = (("ego_collision", "collision", True), ("comfortable", "comfort", True), ("progress_m", "progress m", False))


def _order(key: str, value: Any) -> tuple:
    if key == "level" and value in LEVEL_ORDER:
        return (LEVEL_ORDER.index(value), "")
    return (len(LEVEL_ORDER), str(value))


def comparison(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per scenario and per level: each policy's estimates and its paired difference to idm."""
    out: dict[str, Any] = {"baseline": BASELINE, "by_scenario": [], "by_level": []}
    for key, target in (("scenario", "by_scenario"), ("level", "by_level")):
        groups = group_by(rows, key)
        for (k,), group in sorted(groups.items(), key=lambda kv: _order(key, kv[0][0])):
            for (policy,), prow in sorted(group_by(group, "policy").items()):
                entry: dict[str, Any] = {key: k, "policy": policy, "episodes": len(prow)}
                for col in SUMMARY_COLUMNS:
                    entry[col.title] = col.estimate(prow).as_dict()
                if policy != BASELINE and any(r.get("policy") == BASELINE for r in group):
                    entry[f"minus_{BASELINE}"] = {
                        d.metric: {"value": d.estimate.value, "low": d.estimate.low, "high": d.estimate.high,
                                   "paired_seeds": d.estimate.n, "missing": d.estimate.missing}
                        for d in paired_differences(group, policy, BASELINE)
                    }
                out[target].append(entry)
    return out


def format_comparison(comp: dict[str, Any]) -> str:
    lines = []
    for target, key in (("by_scenario", "scenario"), ("by_level", "level")):
        lines.append(f"{key:<14} {'policy':<18} {'n':>3}  " + "  ".join(f"{t:>26}" for _, t, _ in PRINTED))
        for e in comp[target]:
            cells = []
            for metric, title, is_rate in PRINTED:
                col = {"ego_collision": "collision rate", "comfortable": "comfort pass", "progress_m": "progress [m]"}[metric]
                v = e[col]["value"]
                text = "n/a" if v is None else (f"{v:.0%}" if is_rate else f"{v:.1f}")
                d = e.get(f"minus_{BASELINE}", {}).get(metric)
                if d and d["value"] is not None:
                    fmt = (lambda x: f"{x * 100:+.0f}") if is_rate else (lambda x: f"{x:+.1f}")
                    lo = "" if d["low"] is None else f" [{fmt(d['low'])},{fmt(d['high'])}]"
                    text += f" (d {fmt(d['value'])}{lo})"
                cells.append(f"{text:>26}")
            lines.append(f"{str(e[key]):<14} {e['policy']:<18} {e['episodes']:>3}  " + "  ".join(cells))
        lines.append("")
    lines.append(f"d = difference to {BASELINE} paired by seed (rates in points), 95 % interval")
    return "\n".join(lines)
