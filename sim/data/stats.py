"""A dataset manifest's counts as tables: windows and scored agents per scene, split and
interaction level, speed clamps (vehicles that would have reversed), agents and scored agents
per window, and each scored agent's neighbours within the predictor's local radius per level."""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from scenarios import InteractionLevel
from sim.data.dataset import SPLITS, merge_histograms
from sim.data.extract import LOCAL_RADIUS_M

LEVELS = tuple(level.label for level in InteractionLevel)
#: Agents within the local radius of a scored agent (itself included) at or above which its
#: neighbourhood is "dense" (two hyperedges of S = 4 neighbours).
DENSE_AGENTS = 8
#: Agents within the local radius above which the Hyper-Interactor's hyperedge search leaves
#: exhaustive search.
EXHAUSTIVE_AGENTS = 12


def agents_distribution(hist: Sequence[int]) -> dict[str, float | int | None]:
    """{n, median, p90, share_ge_8, share_gt_12} of a count from its histogram (`hist[k]` = how
    many windows or agents have count k); None where the histogram is empty. Percentiles are
    nearest-rank (np.percentile 'inverted_cdf')."""
    counts = np.asarray(hist, np.int64)
    n = int(counts.sum())
    if n == 0:
        return {"n": 0, "median": None, "p90": None, "share_ge_8": None, "share_gt_12": None}
    values = np.repeat(np.arange(counts.size), counts)
    return {
        "n": n,
        "median": float(np.percentile(values, 50, method="inverted_cdf")),
        "p90": float(np.percentile(values, 90, method="inverted_cdf")),
        "share_ge_8": float(counts[DENSE_AGENTS:].sum() / n),
        "share_gt_12": float(counts[EXHAUSTIVE_AGENTS + 1:].sum() / n),
    }


def agents_table(manifest: Mapping[str, Any]) -> dict[str, dict[str, dict]]:
    """{scene or 'all': {"agents_per_window", "scored_per_window": agents_distribution,
    "neighbours": {level or 'all': agents_distribution}}} from a manifest's histograms."""
    per_scene = manifest["counts"]["per_scene"]
    out: dict[str, dict[str, dict]] = {}
    for name, s in list(per_scene.items()) + [("all", None)]:
        scenes = list(per_scene.values()) if s is None else [s]
        near = {lv: merge_histograms([sc.get("neighbours", {}).get(lv, []) for sc in scenes]) for lv in LEVELS}
        out[name] = {
            "agents_per_window": agents_distribution(merge_histograms([sc.get("agents", []) for sc in scenes])),
            "scored_per_window": agents_distribution(merge_histograms([sc.get("scored", []) for sc in scenes])),
            "neighbours": {**{lv: agents_distribution(h) for lv, h in near.items()},
                           "all": agents_distribution(merge_histograms(list(near.values())))},
        }
    return out


def strong_scenes(manifest: Mapping[str, Any]) -> list[str]:
    """The scenes that contribute scored strong agents."""
    return [name for name, s in manifest["counts"]["per_scene"].items() if s["levels"]["strong"] > 0]


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in list(rows) + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return lines


def _count_rows(c: Mapping[str, Any]) -> list[tuple[str, ...]]:
    """One row per scene and one for all: episodes, crashes, windows, scored agents, windows and
    scored agents per split, scored agents per level (share of the scored), speed clamps."""
    rows = []
    scenes = list(c["per_scene"].items())
    for name, s in scenes + [("all", None)]:
        if s is None:
            s = {"episodes": c["episodes"], "samples": c["samples"], "windows": c.get("windows", c["samples"]),
                 "scored_agents": c.get("scored_agents", sum(c["per_level"].values())),
                 "crashed_episodes": sum(sc.get("crashed_episodes", 0) for _, sc in scenes),
                 "crashed_agents": sum(sc.get("crashed_agents", 0) for _, sc in scenes),
                 "splits": {k: c["per_split"][k].get("scored_agents", 0) for k in SPLITS},
                 "split_windows": {k: c["per_split"][k].get("windows", c["per_split"][k].get("samples", 0)) for k in SPLITS},
                 "levels": c["per_level"],
                 "speed_clamps": c.get("speed_clamps", "-"), "episodes_with_clamps": c.get("episodes_with_clamps", "-")}
        scored = s.get("scored_agents", sum(s["levels"].values()))
        rows.append((name, str(s["episodes"]), str(s.get("crashed_episodes", "-")), str(s.get("crashed_agents", "-")),
                     str(s.get("windows", s["samples"])), str(scored), *(f"{s.get('split_windows', {}).get(k, '-')} / {s['splits'].get(k, 0)}" for k in SPLITS),
                     *(f"{s['levels'][k]} ({100 * s['levels'][k] / max(scored, 1):.0f}%)" for k in LEVELS),
                     str(s.get("speed_clamps", "-")), str(s.get("episodes_with_clamps", "-"))))
    return rows


def format_stats(manifest: Mapping[str, Any]) -> str:
    """Plain-text tables of a manifest's counts (per scene: episodes, windows, scored agents per
    split and level, speed clamps), of the agents and scored agents per window, and of the
    neighbours of each scored agent per level."""
    header = (("scene", "episodes", "crashed episodes", "crashed agents", "windows", "scored")
              + tuple(f"{k} (windows / scored)" for k in SPLITS) + LEVELS + ("clamps", "clamped episodes"))
    lines = _table(header, _count_rows(manifest["counts"]))
    dist = agents_table(manifest)

    def cell(d: Mapping[str, Any], shares: bool = True) -> str:
        if not d["n"]:
            return "-"
        text = f"{d['median']:g} / {d['p90']:g}"
        return text + (f" / {100 * d['share_ge_8']:.0f}% / {100 * d['share_gt_12']:.0f}%" if shares else "")

    lines += ["", "per window (median / p90): agents, scored agents"]
    lines += _table(("scene", "agents", "scored"), [(name, cell(d["agents_per_window"], False),
                                                     cell(d["scored_per_window"], False)) for name, d in dist.items()])
    lines += ["", f"agents within {LOCAL_RADIUS_M:g} m of each scored agent, itself included "
                  f"(median / p90 / share >= {DENSE_AGENTS} / share > {EXHAUSTIVE_AGENTS})"]
    lines += _table(("scene",) + LEVELS + ("all",),
                    [(name, *(cell(d["neighbours"][k]) for k in LEVELS + ("all",))) for name, d in dist.items()])
    lines.append(f"strong agents from {len(strong_scenes(manifest))} scenes: {', '.join(strong_scenes(manifest)) or '-'}")
    return "\n".join(lines)
