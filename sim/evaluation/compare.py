"""Policies compared on a scenario x policy x seed grid (`pioformer compare`, sim/cli/compare.py):
grouped by scenario and interaction level, with every policy's difference to the experiment's
reference policy (`idm` by default) paired by seed (95 % intervals), the primary comparisons
(Holm-corrected per scenario), every pair of policies and the experiment file's targets' verdicts
(sim/evaluation/verdicts.py, sim/evaluation/experiment_file.py), as comparison.json's content and
as printed text.
"""
from __future__ import annotations

from typing import Any, Sequence

from sim.evaluation import verdicts
from sim.evaluation.aggregate import cell_entry, group_by, judged_episodes, paired_differences, void_counts
from sim.evaluation.experiment_file import Experiment
from sim.evaluation.report import LEVEL_ORDER
from sim.evaluation.score import add_scores

#: Printed per group: (metric key, title, is a rate).
PRINTED = (("ego_collision", "collision", True), ("comfortable", "comfort", True), ("progress_m", "progress m", False))


def _order(key: str, value: Any) -> tuple:
    if key == "level" and value in LEVEL_ORDER:
        return (LEVEL_ORDER.index(value), "")
    return (len(LEVEL_ORDER), str(value))


def comparison(rows: Sequence[dict[str, Any]], experiment: Experiment) -> dict[str, Any]:
    """Per scenario and per level: each policy's cell (sim.evaluation.aggregate.cell_entry), its paired
    difference to the experiment's reference and its headroom captured; the primary comparisons (Holm
    per scenario), every pair of policies, and the targets' verdicts (sim/evaluation/verdicts.py)."""
    baseline = experiment.reference
    judged, void = judged_episodes(rows)
    rows = add_scores(judged, experiment.reference)
    out: dict[str, Any] = {
        "baseline": baseline, "void_episodes": void_counts(void), "by_scenario": [], "by_level": [],
        "primary": {"policy": experiment.primary, "opponents": list(experiment.opponents),
                    "metrics": [m for m, _ in verdicts.PRIMARY_METRICS],
                    "correction": "Holm, one family per scenario", "by_scenario": {}},
        "pairs": {"by_scenario": {}, "by_level": {}},
    }
    for key, target in (("scenario", "by_scenario"), ("level", "by_level")):
        groups = group_by(rows, key)
        for (k,), group in sorted(groups.items(), key=lambda kv: _order(key, kv[0][0])):
            policies = sorted({str(r.get("policy")) for r in group})
            out["pairs"][target][str(k)] = verdicts.every_pair(group, policies)
            if key == "scenario":
                out["primary"]["by_scenario"][str(k)] = verdicts.primary_comparisons(group, experiment)
            for (policy,), prow in sorted(group_by(group, "policy").items()):
                entry: dict[str, Any] = {key: k, "policy": policy, **cell_entry(prow)}
                entry["headroom captured"] = verdicts.headroom(group, policy, experiment)
                if policy != baseline and any(r.get("policy") == baseline for r in group):
                    entry[f"minus_{baseline}"] = {
                        d.metric: {"value": d.estimate.value, "low": d.estimate.low, "high": d.estimate.high,
                                   "paired_seeds": d.estimate.n, "missing": d.estimate.missing}
                        for d in paired_differences(group, policy, baseline)
                    }
                out[target].append(entry)
    scenarios = [e["scenario"] for e in out["by_scenario"]]
    out["targets"] = verdicts.target_verdicts(rows, list(dict.fromkeys(scenarios)), experiment)
    return out


def format_comparison(comp: dict[str, Any]) -> str:
    """comparison.json's content as printed text: the cells with their paired differences to the
    baseline, the primary comparisons and the targets' verdicts."""
    baseline = comp["baseline"]
    lines = []
    for target, key in (("by_scenario", "scenario"), ("by_level", "level")):
        lines.append(f"{key:<14} {'policy':<18} {'n':>3}  " + "  ".join(f"{t:>26}" for _, t, _ in PRINTED))
        for e in comp[target]:
            cells = []
            for metric, title, is_rate in PRINTED:
                col = {"ego_collision": "collision rate", "comfortable": "comfort pass", "progress_m": "progress [m]"}[metric]
                v = e[col]["value"]
                text = "n/a" if v is None else (f"{v:.0%}" if is_rate else f"{v:.1f}")
                d = e.get(f"minus_{baseline}", {}).get(metric)
                if d and d["value"] is not None:
                    fmt = (lambda x: f"{x * 100:+.0f}") if is_rate else (lambda x: f"{x:+.1f}")
                    lo = "" if d["low"] is None else f" [{fmt(d['low'])},{fmt(d['high'])}]"
                    text += f" (d {fmt(d['value'])}{lo})"
                cells.append(f"{text:>26}")
            lines.append(f"{str(e[key]):<14} {e['policy']:<18} {e['episodes']:>3}  " + "  ".join(cells))
        lines.append("")
    lines.append(f"d = difference to {baseline} paired by seed (rates in points), 95 % interval")
    primary = comp.get("primary", {})
    for scenario, comps in primary.get("by_scenario", {}).items():
        for c in comps:
            lines.append(f"primary {scenario:<14} {c['policy']} - {c['versus']:<12} {c['metric']:<19} "
                         f"{c['difference']:+.3f} [{c['low']:+.3f}, {c['high']:+.3f}]  {c['test']} p={c['p']:.3g} "
                         f"Holm p={c['p_holm']:.3g} ({c['paired_seeds']} seeds)")
    for t in comp.get("targets", []):
        lines.append(f"target  {t['scenario']:<14} {t['target']:<45} {t['value']:>8} {t['interval']:<20} {t['verdict']}")
    return "\n".join(lines)
