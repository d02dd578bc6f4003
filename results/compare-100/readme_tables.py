"""The main README's compact tables of this grid, printed from its comparison.json (Markdown).

    python results/compare-100/readme_tables.py results/compare-100/comparison.json   (in the venv)

1. CLS / at-fault rate / all collisions per scenario for the policies of PIVOT;
2. every cell (scenario x policy) with intervals;
3. each level's cells with the headroom captured;
4. the primary comparisons with their Holm-corrected p-values;
5. the strong level's pooled pairs of pioformer-planner (secondary comparisons, uncorrected);
6. each target's verdicts, grouped (confirmed / met / missed, with the scenarios);
7. the strong level's other pairs the README cites (cv-planner - oracle-planner, pdm-closed -
   pdm-closed-pioformer);
8. from episodes.jsonl beside comparison.json: the strong level's judged episodes per policy,
   collisions and at-fault collisions by type, planner fallback steps per episode by reason
   (every finished line: mid-pass, episodes.jsonl holds more than comparison.json covers).
"""
import collections
import json
import sys
from pathlib import Path

from scenarios import get_scenario
from sim.evaluation.aggregate import judged_episodes
from sim.loop.run_dir import read_episodes

PIVOT = ["pioformer-planner", "ctn-planner", "cv-planner", "pdm-closed", "idm", "oracle-planner"]
POLICIES = PIVOT + ["pdm-closed-pioformer", "pioformer-planner-dipp"]
# A pair's difference is printed in points for rates and CLS, in metres / seconds otherwise.
SCALE = {"ego_collision": 100, "at_fault_collision": 100, "cls": 100, "progress_m": 1, "min_ttc_s": 1}


def discordant_note(pair, reverse=False):
    """' (a/b)': the McNemar pair's discordant seeds (swapped with `reverse`), '' for other tests."""
    if "discordant" not in pair:
        return ""
    a, b = pair["discordant"][::-1] if reverse else pair["discordant"]
    return f" ({a}/{b})"


def pct(c):
    return "-" if c["value"] is None else f"{100 * c['value']:.0f} % [{100 * c['low']:.0f}, {100 * c['high']:.0f}]"


def num(c, digits=1, scale=1):
    if c["value"] is None:
        return "-"
    return f"{scale * c['value']:.{digits}f} [{scale * c['low']:.{digits}f}, {scale * c['high']:.{digits}f}]"


def headroom(h):
    if not h:
        return "-"
    if h.get("value") is None:
        return "n/a"
    return f"{100 * h['value']:.0f} % [{100 * h['low']:.0f}, {100 * h['high']:.0f}]"


def main(path):
    d = json.load(open(path))
    cells = {(e["scenario"], e["policy"]): e for e in d["by_scenario"]}
    levels = {s: get_scenario(s).level.name.lower() for s in d["scenarios"]}
    print(f"void episodes: {d.get('void_episodes')}\n")
    print("| scenario | " + " | ".join(PIVOT) + " |")
    print("|---|" + "---|" * len(PIVOT))
    for s in d["scenarios"]:
        row = []
        for p in PIVOT:
            e = cells.get((s, p))
            row.append("-" if not e else f"{100 * e['CLS']['value']:.0f} / {100 * e['at-fault collisions']['value']:.0f} % / "
                                         f"{100 * e['collision rate']['value']:.0f} %")
        print(f"| {s} ({levels.get(s)}) | " + " | ".join(row) + " |")
    print("\n| scenario | policy | n | at-fault collisions | all collisions | CLS | comfortable | progress [m] |")
    print("|---|---|---|---|---|---|---|---|")
    for s in d["scenarios"]:
        for p in POLICIES:
            e = cells.get((s, p))
            if e:
                print(f"| {s} | {p} | {e['episodes']} | {pct(e['at-fault collisions'])} | {pct(e['collision rate'])} | "
                      f"{num(e['CLS'], 0, 100)} | {pct(e['comfort pass'])} | {num(e['progress [m]'])} |")
    print("\n| level | policy | n | at-fault collisions | all collisions | CLS | comfortable | progress [m] | "
          "headroom (collisions) | headroom (progress) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for e in d["by_level"]:
        h = e.get("headroom captured") or {}
        print(f"| {e['level']} | {e['policy']} | {e['episodes']} | {pct(e['at-fault collisions'])} | "
              f"{pct(e['collision rate'])} | {num(e['CLS'], 0, 100)} | {pct(e['comfort pass'])} | "
              f"{num(e['progress [m]'])} | {headroom(h.get('ego_collision'))} | {headroom(h.get('progress_m'))} |")
    print("\n| scenario | versus | metric (discordant) | seeds | difference [95 %] | p | p Holm |")
    print("|---|---|---|---|---|---|---|")
    for s, comparisons in d["primary"]["by_scenario"].items():
        for c in comparisons:
            print(f"| {s} | {c['versus']} | {c['metric']}{discordant_note(c)} | {c['paired_seeds']} | "
                  f"{100 * c['difference']:+.1f} [{100 * c['low']:+.1f}, {100 * c['high']:+.1f}] | "
                  f"{c['p']:.3g} | {c['p_holm']:.3g} |")

    print("\n| strong level: pioformer-planner versus | metric (discordant) | seeds | difference [95 %] | test | p |")
    print("|---|---|---|---|---|---|")
    for c in d["pairs"]["by_level"].get("strong", []):
        if "pioformer-planner" not in (c["policy"], c["versus"]):
            continue
        sign = 1 if c["policy"] == "pioformer-planner" else -1  # always pioformer-planner minus the other
        other = c["versus"] if sign == 1 else c["policy"]
        k = SCALE[c["metric"]]
        lo, hi = sorted((sign * k * c["low"], sign * k * c["high"]))
        print(f"| {other} | {c['metric']}{discordant_note(c, reverse=sign == -1)} | "
              f"{c['paired_seeds']} | {sign * k * c['difference']:+.1f} [{lo:+.1f}, {hi:+.1f}] | {c['test']} | {c['p']:.2g} |")

    print("\n| target | confirmed | met (not confirmed) | missed |")
    print("|---|---|---|---|")
    by_target: dict[str, dict[str, list[str]]] = {}
    for t in d["targets"]:
        cell = f"{t['scenario']} {t['value']} {t['interval']}"
        by_target.setdefault(t["target"], {"confirmed": [], "met": [], "missed": []})[t["verdict"]].append(cell)
    for target, verdicts in by_target.items():
        print(f"| {target} | " + " | ".join("; ".join(verdicts[v]) or "-" for v in ("confirmed", "met", "missed")) + " |")

    print("\n| strong level | metric (discordant) | seeds | difference [95 %] | p |")
    print("|---|---|---|---|---|")
    for c in d["pairs"]["by_level"].get("strong", []):
        if (c["policy"], c["versus"]) in (("cv-planner", "oracle-planner"), ("pdm-closed", "pdm-closed-pioformer")):
            k = SCALE[c["metric"]]
            print(f"| {c['policy']} - {c['versus']} | {c['metric']}{discordant_note(c)} | {c['paired_seeds']} | "
                  f"{k * c['difference']:+.1f} [{k * c['low']:+.1f}, {k * c['high']:+.1f}] | {c['p']:.2g} |")
    run_dir = Path(path).parent
    if (run_dir / "episodes.jsonl").is_file():
        strong = {s for s, level in levels.items() if level == "strong"}
        judged, _void = judged_episodes(r for r in read_episodes(run_dir) if not r.get("error"))
        rows = [r for r in judged if r["scenario"] in strong]
        print("\n| strong level | judged | collisions by type | at fault by type | fallback steps / episode (by reason) |")
        print("|---|---|---|---|---|")
        for p in POLICIES:
            sub = [r for r in rows if r["policy"] == p]
            if not sub:
                continue
            types = collections.Counter(r["collision_type"] for r in sub if r.get("ego_collision"))
            fault = collections.Counter(r["collision_type"] for r in sub if r.get("at_fault_collision"))
            reasons = collections.Counter()
            for r in sub:
                reasons.update(r.get("planner_fallback_reasons") or {})
            steps = sum(r.get("planner_fallbacks") or 0 for r in sub) / len(sub)
            print(f"| {p} | {len(sub)} | {sum(types.values())} {dict(types.most_common())} | "
                  f"{sum(fault.values())} {dict(fault.most_common())} | {steps:.1f} "
                  f"{ {k: round(v / len(sub), 1) for k, v in reasons.most_common()} } |")


if __name__ == "__main__":
    main(sys.argv[1])
