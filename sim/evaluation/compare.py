"""`pioformer compare`: the scenario x policy x seed grid, grouped by scenario and interaction level,
with every policy's difference to `idm` paired by seed (95 % intervals), the primary comparisons
(Holm-corrected per scenario), every pair of policies and the targets' verdicts (sim/evaluation/verdicts.py).
Seeds start at 100000 by default; seeds of the default dataset are refused unless --allow-dataset-seeds.

The grid runs exactly as `pioformer run` (same episodes.jsonl / summary.json / logs layout,
resumable), then writes `comparison.json` and the report, and prints the comparison.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any, Sequence

from scenarios import parse_scenarios
from predictor.atomic_io import write_text_atomic

BASELINE = "idm"
DEFAULT_POLICIES = "pioformer-planner,ctn-planner,cv-planner,static-planner,idm"
DEFAULT_EPISODES = 20
#: Printed per group: (metric key, title, is a rate).
PRINTED = (("ego_collision", "collision", True), ("comfortable", "comfort", True), ("progress_m", "progress m", False))


def _order(key: str, value: Any) -> tuple:
    from sim.evaluation.report import LEVEL_ORDER

    if key == "level" and value in LEVEL_ORDER:
        return (LEVEL_ORDER.index(value), "")
    return (len(LEVEL_ORDER), str(value))


def comparison(rows: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Per scenario and per level: each policy's cell (sim.evaluation.aggregate.cell_entry), its paired
    difference to idm and its headroom captured; the primary comparisons (Holm per scenario), every
    pair of policies, and the targets' verdicts (sim/evaluation/verdicts.py)."""
    from sim.evaluation.aggregate import cell_entry, group_by, paired_differences
    from sim.evaluation.score import add_scores
    from sim.evaluation import verdicts

    rows = add_scores(rows)
    out: dict[str, Any] = {
        "baseline": BASELINE, "by_scenario": [], "by_level": [],
        "primary": {"policy": verdicts.PRIMARY_POLICY, "opponents": list(verdicts.PRIMARY_OPPONENTS),
                    "metrics": [m for m, _ in verdicts.PRIMARY_METRICS],
                    "correction": "Holm, one family per scenario", "by_scenario": {}},
        "pairs": {"by_scenario": {}, "by_level": {}},
    }
    for key, target in (("scenario", "by_scenario"), ("level", "by_level")):
        groups = group_by(rows, key)
        for (k, ), group in sorted(groups.items(), key=lambda kv: _order(key, kv[0][0])):
            pooled = key == "level"  # pair within a scenario: one seed is one episode per scenario
            policies = sorted({str(r.get("policy")) for r in group})
            out["pairs"][target][str(k)] = verdicts.every_pair(group, policies, pooled)
            if key == "scenario":
                out["primary"]["by_scenario"][str(k)] = verdicts.primary_comparisons(group)
            paired_group = [dict(r, seed=f"{r.get('scenario')}#{r.get('seed')}") for r in group] if pooled else group
            for (policy,), prow in sorted(group_by(group, "policy").items()):
                entry: dict[str, Any] = {key: k, "policy": policy, **cell_entry(prow)}
                entry["headroom captured"] = verdicts.headroom(group, policy, pooled)
                if policy != BASELINE and any(r.get("policy") == BASELINE for r in group):
                    entry[f"minus_{BASELINE}"] = {
                        d.metric: {"value": d.estimate.value, "low": d.estimate.low, "high": d.estimate.high,
                                   "paired_seeds": d.estimate.n, "missing": d.estimate.missing}
                        for d in paired_differences(paired_group, policy, BASELINE)
                    }
                out[target].append(entry)
    scenarios = [e["scenario"] for e in out["by_scenario"]]
    out["targets"] = verdicts.target_verdicts(rows, list(dict.fromkeys(scenarios)))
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
    primary = comp.get("primary", {})
    for scenario, comps in primary.get("by_scenario", {}).items():
        for c in comps:
            lines.append(f"primary {scenario:<14} {c['policy']} - {c['versus']:<12} {c['metric']:<19} "
                         f"{c['difference']:+.3f} [{c['low']:+.3f}, {c['high']:+.3f}]  {c['test']} p={c['p']:.3g} "
                         f"Holm p={c['p_holm']:.3g} ({c['paired_seeds']} seeds)")
    for t in comp.get("targets", []):
        lines.append(f"target  {t['scenario']:<14} {t['target']:<45} {t['value']:>8} {t['interval']:<20} {t['verdict']}")
    return "\n".join(lines)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from sim.loop.runner import BACKENDS, DEFAULT_WORKERS

    parser.add_argument("--scenarios", default=None, help="comma list of scenarios or 'all' (default all)")
    parser.add_argument("--policies", default=DEFAULT_POLICIES, help=f"comma list of policies (default {DEFAULT_POLICIES})")
    parser.add_argument("--episodes", type=int, default=DEFAULT_EPISODES, help="seeds per scenario and policy")
    from sim.loop.runner import CLOSED_LOOP_FIRST_SEED

    parser.add_argument("--seed", type=int, default=CLOSED_LOOP_FIRST_SEED,
                        help=f"first seed; the same seeds for every policy (default {CLOSED_LOOP_FIRST_SEED}: no dataset uses it)")
    parser.add_argument("--allow-dataset-seeds", action="store_true",
                        help="allow seeds the default dataset also uses (its predictors trained on those episodes)")
    parser.add_argument("--out", required=True, help="run directory (resumed if it exists)")
    parser.add_argument("--workers", type=int, default=DEFAULT_WORKERS, help="worker processes")
    parser.add_argument("--backend", choices=BACKENDS, default="local")
    parser.add_argument("--gif", action="store_true", help="GIFs of chosen episodes in the report")
    parser.add_argument("--max-steps", type=int, default=None, help="cut every episode after this many steps (smoke tests)")
    parser.add_argument("--planner-config", default=None,
                        help="JSON file of planner overrides (PlannerConfig fields; nested weights/margins/solver)")


def main(args: argparse.Namespace) -> int:
    from sim.loop.policies import parse_policies
    from sim.evaluation.report import read_episodes
    from sim.loop.runner import check_policies, check_seeds, finish_run, make_tasks, read_planner_overrides, run_grid

    scenarios = [s.name for s in parse_scenarios(args.scenarios)]
    check_seeds(scenarios, args.seed, args.episodes, args.allow_dataset_seeds)
    policies = parse_policies(args.policies)
    check_policies(policies)
    names = [p.name for p in policies]
    if BASELINE not in names:
        print(f"note: {BASELINE} is not in --policies; no paired differences will be computed")
    out_dir = Path(args.out)
    tasks = make_tasks(scenarios, names, args.episodes, args.seed, args.max_steps,
                       read_planner_overrides(args.planner_config))
    ran, skipped = run_grid(tasks, out_dir, workers=args.workers, backend=args.backend)
    print(f"{ran} episodes run, {skipped} already done in {out_dir}")
    wanted = {t.key for t in tasks}
    rows = [r for r in read_episodes(out_dir) if r.get("key") in wanted and not r.get("error")]
    comp = comparison(rows)
    comp.update(scenarios=scenarios, policies=names, episodes=args.episodes, seed=args.seed)
    from sim.loop.runner import json_safe

    path = out_dir / "comparison.json"
    write_text_atomic(path, json.dumps(json_safe(comp), indent=1, allow_nan=False))
    print(format_comparison(comp))
    print(f"comparison: {path}")
    finish_run(out_dir, gifs=args.gif)
    return 0
