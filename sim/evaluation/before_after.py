"""One policy before and after a change, paired by scenario and seed (`pioformer before-after`).

Two run directories of the same grid (the same scenarios, policies and seeds, e.g. a planner
change run on the same predictor weights) are read with sim.evaluation.report.episode_rows, so
every episode with its log is re-scored by today's metrics and both halves are judged alike.
For the chosen policy, per scenario:

- rates (ego collision, at fault, moving into another car, comfortable): each half's rate with
  its Wilson interval, and after - before paired by seed (paired bootstrap interval, exact
  McNemar test on the discordant seeds);
- progress as a fraction of the baseline's (the experiment's reference policy, `idm` by default)
  in the same run and on the same seeds (ratio of means, bootstrap over seeds);
- collisions by type and comfort failures by check;
- each half's verdict on the experiment file's before-after targets (`[[before_after.targets]]`,
  sim/evaluation/experiment_file.py): *confirmed*, *met* or *missed* (sim.evaluation.statistics.verdict).

"Moving into another car" is a collision of type ACTIVE_FRONT (the other touches the ego's
front edge while the ego moves) or STOPPED_TRACK (the ego moving into a stopped car): the
collisions a planner is to blame for whatever the other car did.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

from sim.evaluation import statistics as st
from sim.evaluation.aggregate import (collision_type_counts, comfort_failure_counts, group_by, judged_episodes,
                                      rate)
from sim.rules.collisions import ACTIVE_FRONT, STOPPED_TRACK
from sim.evaluation.experiment_file import BEFORE_AFTER_METRICS, Experiment, Target, load_experiment
from sim.evaluation.verdicts import compare_pair, paired_values
from sim.errors import ArgumentError

#: Collision types in which the moving ego runs into the other car.
MOVING_INTO_TYPES = (ACTIVE_FRONT, STOPPED_TRACK)
#: (row key, title) of the rates compared; `moving_into_collision` is derived here.
RATES = (("ego_collision", "ego collision"), ("at_fault_collision", "at fault"),
         ("moving_into_collision", "moving into a car"), ("comfortable", "comfortable"))
HALVES = ("before", "after")


def with_moving_into(row: Mapping[str, Any]) -> dict[str, Any]:
    """The row plus `moving_into_collision` (None where the row has no collision types)."""
    out = dict(row)
    types = row.get("collision_types")
    out["moving_into_collision"] = None if types is None else any(t in MOVING_INTO_TYPES for t in types)
    return out


def load_rows(run_dir: str | Path) -> list[dict[str, Any]]:
    """The run's finished episodes, re-scored from their logs; refuses episodes scored only by an older version."""
    from sim.evaluation.report import episode_rows

    path = Path(run_dir)
    if not path.is_dir():
        raise ArgumentError(f"{path}: not a run directory (give the --out folder of `pioformer run` or `compare`)")
    rows, _ = judged_episodes(r for r in episode_rows(path) if not r.get("error"))
    if not rows:
        raise ArgumentError(f"{path}: no finished episode in episodes.jsonl or logs/")
    stale = [r.get("key", "?") for r in rows if "collision_types" not in r]
    if stale:
        raise ArgumentError(f"{path}: {len(stale)} episodes (e.g. {stale[0]}) have no log and were scored by an older "
                            "version; keep the run's logs/ folder or re-run those seeds so both halves are scored alike")
    return [with_moving_into(r) for r in rows]


def paired_rate_change(before: Sequence[Mapping[str, Any]], after: Sequence[Mapping[str, Any]],
                       key: str) -> dict[str, Any] | None:
    """after - before of a rate over the seeds both halves scored (one policy's rows of each half;
    sim.evaluation.verdicts.compare_pair: paired bootstrap, exact McNemar); None without a pair."""
    rows = [dict(r, policy=name) for name, half in (("before", before), ("after", after)) for r in half]
    return compare_pair(rows, "after", "before", key, "rate")


def progress_of_baseline(rows: Sequence[Mapping[str, Any]], policy: str, baseline: str) -> dict[str, Any] | None:
    """mean progress of `policy` / mean progress of `baseline` over the seeds both have, bootstrap interval."""
    seeds, v = paired_values(rows, (policy, baseline), "progress_m")
    if not seeds:
        return None
    ratio, _ = st.bootstrap_ratio(lambda i: v[i, 0].mean(axis=1), lambda i: v[i, 1].mean(axis=1), len(seeds))
    return {"value": ratio.value, "low": ratio.low, "high": ratio.high, "paired_seeds": len(seeds)}


def _progress_key(baseline: str) -> str:
    return f"progress of {baseline}"


def target_verdicts(scenario: str, half: Mapping[str, Any], targets: Sequence[Target],
                    baseline: str) -> list[dict[str, Any]]:
    """The half's verdicts on the targets that apply to the scenario: target, metric, value, interval, verdict."""
    out = []
    titles = dict(RATES)
    for target in targets:
        if not target.applies_to(scenario):
            continue
        kind = BEFORE_AFTER_METRICS[target.metric].kind
        if kind == "count":  # collisions moving into a car, no interval
            value, low, high = float(sum(half["collisions by type"][t] for t in MOVING_INTO_TYPES)), None, None
        else:
            e = half[titles[target.metric]] if kind == "rate" else half[_progress_key(baseline)]
            if e is None:
                continue
            value, low, high = e["value"], e["low"], e["high"]
        v = st.verdict(value, low, high, target.threshold_for(scenario), target.at_least)
        if v is not None:
            out.append({"target": target.describe(BEFORE_AFTER_METRICS, scenario, baseline), "metric": target.metric,
                        "value": value, "low": low, "high": high, "verdict": v})
    return out


def before_after(before: Sequence[Mapping[str, Any]], after: Sequence[Mapping[str, Any]], policy: str,
                 experiment: Experiment | None = None) -> dict[str, Any]:
    """{policy, baseline, scenarios: {scenario: {before, after, change}}} for every scenario both halves
    ran the policy in; the baseline and the targets are the experiment's (default: the shipped file's)."""
    experiment = experiment or load_experiment()
    baseline = experiment.reference
    halves = {"before": group_by(before, "scenario"), "after": group_by(after, "scenario")}
    scenarios = [s[0] for s in halves["after"] if s in halves["before"]]
    if not scenarios:
        raise ArgumentError("the two runs share no scenario: give two runs of the same grid")
    out: dict[str, Any] = {"policy": policy, "baseline": baseline, "scenarios": {}}
    for scenario in scenarios:
        entry: dict[str, Any] = {}
        mine_of: dict[str, list] = {}
        for name in HALVES:
            rows = halves[name][(scenario,)]
            mine = mine_of[name] = [r for r in rows if r.get("policy") == policy]
            if not mine:
                raise ArgumentError(f"the {name} run has no {policy!r} episode in {scenario!r}: choose --policy among "
                                    f"{sorted({str(r.get('policy')) for r in rows})}")
            half: dict[str, Any] = {"episodes": len(mine)}
            for key, title in RATES:
                half[title] = rate(r.get(key) for r in mine).as_dict()
            half["collisions by type"] = collision_type_counts(mine)
            half["comfort failures by check"] = comfort_failure_counts(mine)
            half[_progress_key(baseline)] = progress_of_baseline(rows, policy, baseline)
            half["targets"] = target_verdicts(scenario, half, experiment.before_after_targets, baseline)
            entry[name] = half
        entry["change"] = {title: paired_rate_change(mine_of["before"], mine_of["after"], key) for key, title in RATES}
        out["scenarios"][scenario] = entry
    return out


def _pct(e: Mapping[str, Any] | None) -> str:
    if not e or e.get("value") is None:
        return "n/a"
    return f"{e['value']:.0%} [{e['low']:.0%}, {e['high']:.0%}]"


def _change(c: Mapping[str, Any] | None) -> str:
    if not c:
        return "n/a"
    return f"{100 * c['difference']:+.0f} [{100 * c['low']:+.0f}, {100 * c['high']:+.0f}], p {c['p']:.2g}"


def format_markdown(result: Mapping[str, Any], before_name: str, after_name: str) -> str:
    """The comparison as Markdown: one table of rates and progress, one of the targets."""
    policy, progress = result["policy"], _progress_key(result["baseline"])
    lines = [f"# {policy}: before ({before_name}) and after ({after_name})", "",
             "Rates with 95 % Wilson intervals; change = after - before in points, paired by seed, with a 95 % "
             "paired-bootstrap interval and the exact McNemar p on the discordant seeds. Progress is the policy's "
             f"mean over the {result['baseline']} episodes' mean on the same seeds of the same run (95 % bootstrap "
             "interval).", ""]
    header = ["scenario", "n"]
    for _, title in RATES:
        header += [f"{title} before", f"{title} after", f"{title} change"]
    header += [f"{progress} before", f"{progress} after"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for scenario, e in result["scenarios"].items():
        cells = [scenario, f"{e['before']['episodes']} / {e['after']['episodes']}"]
        for _, title in RATES:
            cells += [_pct(e["before"][title]), _pct(e["after"][title]), _change(e["change"][title])]
        cells += [_pct(e["before"][progress]), _pct(e["after"][progress])]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Collisions by type and comfort failures by check (before -> after):", "",
              "| scenario | collisions by type | comfort failures by check |", "|---|---|---|"]
    for scenario, e in result["scenarios"].items():
        types = ", ".join(f"{t} {e['before']['collisions by type'][t]} -> {n}"
                          for t, n in e["after"]["collisions by type"].items()
                          if n or e["before"]["collisions by type"].get(t))
        checks = ", ".join(f"{c} {e['before']['comfort failures by check'][c]} -> {n}"
                           for c, n in e["after"]["comfort failures by check"].items()
                           if n or e["before"]["comfort failures by check"].get(c))
        lines.append(f"| {scenario} | {types or 'none'} | {checks or 'none'} |")
    lines += ["", f"Targets of {policy} (confirmed: the 95 % interval's far end meets it too; met: only the point "
              "estimate; missed):", "", "| scenario | target | before | after |", "|---|---|---|---|"]
    for scenario, e in result["scenarios"].items():
        before = {t["target"]: t for t in e["before"]["targets"]}
        for t in e["after"]["targets"]:
            lines.append(f"| {scenario} | {t['target']} | {_verdict_cell(before.get(t['target']))} | "
                         f"{_verdict_cell(t)} |")
    return "\n".join(lines) + "\n"


def _verdict_cell(t: Mapping[str, Any] | None) -> str:
    if t is None:
        return "n/a"
    if BEFORE_AFTER_METRICS[t["metric"]].kind == "count":
        return f"{t['value']:.0f} collisions, **{t['verdict']}**"
    interval = "" if t.get("low") is None else f" [{t['low']:.0%}, {t['high']:.0%}]"
    return f"{t['value']:.0%}{interval}, **{t['verdict']}**"
