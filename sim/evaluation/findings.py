"""What a run says, in plain sentences: the report's opening section.

Per interaction level: which policy collides least, whether the experiment's primary policy
collides less or more than each of its opponents (the paired difference of the ego-collision
rate with its 95 % paired-bootstrap interval and the exact McNemar p), the headroom it captures
between the experiment's floor and ceiling (sim/evaluation/verdicts.py headroom), and the verdicts
of the experiment file's targets on that level; then one sentence counting every target's verdicts.
A difference is called a difference only where its interval excludes 0.
"""
from __future__ import annotations

from collections import Counter
from typing import Any, Mapping, Sequence

from sim.evaluation import statistics as st
from sim.evaluation.aggregate import group_by, rate
from sim.evaluation.experiment_file import Experiment
from sim.evaluation.verdicts import compare_pair, headroom, paired_values

#: The rate the findings compare policies on.
COLLISION_METRIC = "ego_collision"


def _pct(x: float) -> str:
    return f"{x:.1%}"


def _interval(low: float | None, high: float | None, fmt=_pct) -> str:
    return "" if low is None or high is None else f" [{fmt(low)}, {fmt(high)}]"


def lowest_collision_rate(rows: Sequence[Mapping[str, Any]]) -> str:
    """One sentence: the policies with the lowest ego-collision rate over `rows`, with its interval."""
    estimates = [(p, rate(r.get(COLLISION_METRIC) for r in g)) for (p,), g in sorted(group_by(rows, "policy").items())]
    estimates = [(str(p), e) for p, e in estimates if e.value is not None]
    if not estimates:
        return ""
    if all(e.value == 0.0 for _, e in estimates):
        return "No policy collided."
    lowest = min(e.value for _, e in estimates)
    best = [(p, e) for p, e in estimates if e.value == lowest]
    if len(best) > 1:
        return f"The lowest collision rate, {_pct(lowest)}, is shared by {', '.join(p for p, _ in best)}."
    policy, e = best[0]
    return (f"The lowest collision rate is {policy}'s, {_pct(e.value)}{_interval(e.low, e.high)} of "
            f"{e.n} episodes.")


def collides_less(rows: Sequence[Mapping[str, Any]], policy: str, versus: str) -> str:
    """One sentence: `policy` against `versus` on the ego-collision rate, paired by scenario and seed."""
    c = compare_pair(rows, policy, versus, COLLISION_METRIC, "rate")
    if c is None:
        return ""
    _, values = paired_values(rows, (policy, versus), COLLISION_METRIC)
    ours, theirs = values.mean(axis=0)
    n = c["paired_seeds"]
    if ours == 0.0 and theirs == 0.0:
        return f"Neither {policy} nor {versus} collided in their {n} paired episodes."
    points = lambda x: f"{100 * x:+.1f}"  # noqa: E731
    if c["high"] < 0.0:
        verdict = f"{policy} collides less than {versus}"
    elif c["low"] > 0.0:
        verdict = f"{policy} collides more than {versus}"
    else:
        verdict = f"{policy} and {versus} collide about as often (the interval includes 0)"
    only_a, only_b = c["discordant"]
    return (f"{verdict}: {_pct(ours)} against {_pct(theirs)} of {n} paired episodes, "
            f"{points(c['difference'])} points{_interval(c['low'], c['high'], points)} (exact McNemar "
            f"p = {c['p']:.2g} on the {only_a} + {only_b} episodes where only one of the two collided).")


def headroom_sentence(rows: Sequence[Mapping[str, Any]], policy: str, experiment: Experiment) -> str:
    """One sentence: the headroom `policy` captures between the floor and the ceiling, per metric."""
    h = headroom(rows, policy, experiment)
    if h is None:
        return ""
    parts = []
    for metric, title in (("ego_collision", "collisions"), ("progress_m", "progress")):
        e = h.get(metric)
        if not e:
            continue
        if e.get("value") is None:
            parts.append(f"none measurable in {title} ({experiment.ceiling} is not measurably better there)")
        else:
            parts.append(f"{_pct(e['value'])}{_interval(e['low'], e['high'])} in {title}")
    if not parts:
        return ""
    return (f"Of the headroom between {experiment.floor} (floor) and {experiment.ceiling} (ceiling), "
            f"{policy} captures " + " and ".join(parts) + ".")


def target_sentence(checks: Sequence[Mapping[str, Any]]) -> str:
    """The verdicts of some targets, one clause each."""
    if not checks:
        return ""
    clauses = [f"{c['target']}: {c['verdict']} ({c['value']}{' ' + c['interval'] if c['interval'] else ''}"
               f"{', ' + c['miss'] + ' from the threshold' if c['miss'] else ''})" for c in checks]
    return "Targets: " + "; ".join(clauses) + "."


def level_findings(rows: Sequence[Mapping[str, Any]], level: str, policy: str | None, experiment: Experiment,
                   checks: Sequence[Mapping[str, Any]]) -> str:
    """The paragraph of one interaction level (its rows; `policy` the one the targets are about)."""
    scenes = list(dict.fromkeys(str(r.get("scenario")) for r in rows))
    sentences = [f"{level.capitalize()} interaction ({', '.join(scenes)}, {len(rows)} episodes).",
                 lowest_collision_rate(rows)]
    present = {r.get("policy") for r in rows}
    if policy in present:
        sentences += [collides_less(rows, policy, b) for b in experiment.opponents if b in present and b != policy]
        sentences.append(headroom_sentence(rows, policy, experiment))
    sentences.append(target_sentence([c for c in checks if c["scenario"] == f"{level} level"]))
    return " ".join(s for s in sentences if s)


def verdict_count(checks: Sequence[Mapping[str, Any]], policy: str) -> str:
    """One sentence counting the targets' verdicts of `policy`."""
    if not checks:
        return ""
    counts = Counter(c["verdict"] for c in checks)
    return (f"Of {len(checks)} targets of {policy} (the Targets section below), {counts[st.CONFIRMED]} are "
            f"confirmed (the 95 % interval meets them), {counts[st.MET]} met (the point estimate does) and "
            f"{counts[st.MISSED]} missed.")
