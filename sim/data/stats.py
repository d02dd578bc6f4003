"""A dataset manifest's sample counts per scene, split and interaction level, its speed clamp
events (vehicles that would have reversed) and its agents per sample per scene and level, as tables."""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from scenarios import InteractionLevel
from sim.data.dataset import SPLITS, merge_histograms

LEVELS = tuple(level.label for level in InteractionLevel)
#: Agents per sample at or above which a scene is "dense" (two hyperedges of S = 4 neighbours).
DENSE_AGENTS = 8
#: Agents per sample above which the Hyper-Interactor's hyperedge search leaves exhaustive search.
EXHAUSTIVE_AGENTS = 12


def agents_distribution(hist: Sequence[int]) -> dict[str, float | int | None]:
    """{n, median, p90, share_ge_8, share_gt_12} of agents per sample from a histogram
    (`hist[k]` = samples with k agents); None where there are no samples. Percentiles are
    nearest-rank on the samples (np.percentile 'inverted_cdf')."""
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
    """{scene or 'all': {level or 'all': agents_distribution}} from a manifest's histograms."""
    per_scene = manifest["counts"]["per_scene"]
    out: dict[str, dict[str, dict]] = {}
    for name, s in list(per_scene.items()) + [("all", None)]:
        scenes = per_scene.values() if s is None else [s]
        by_level = {lv: merge_histograms([sc.get("agents", {}).get(lv, []) for sc in scenes]) for lv in LEVELS}
        out[name] = {lv: agents_distribution(h) for lv, h in by_level.items()}
        out[name]["all"] = agents_distribution(merge_histograms(list(by_level.values())))
    return out


def strong_scenes(manifest: Mapping[str, Any]) -> list[str]:
    """The scenes that contribute strong samples."""
    return [name for name, s in manifest["counts"]["per_scene"].items() if s["levels"]["strong"] > 0]


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in list(rows) + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return lines


def format_stats(manifest: Mapping[str, Any]) -> str:
    """Plain-text tables of a manifest's counts (per scene: episodes, samples, split, level, speed
    clamps) and of the agents per sample per scene and level."""
    c = manifest["counts"]
    header = ("scene", "episodes", "crashed", "samples") + SPLITS + LEVELS + ("clamps", "clamped episodes")
    rows = []
    for name, s in c["per_scene"].items():
        total = max(s["samples"], 1)
        rows.append((name, str(s["episodes"]), str(s.get("crashed_episodes", "-")), str(s["samples"]),
                     *(str(s["splits"][k]) for k in SPLITS),
                     *(f"{s['levels'][k]} ({100 * s['levels'][k] / total:.0f}%)" for k in LEVELS),
                     str(s.get("speed_clamps", "-")), str(s.get("episodes_with_clamps", "-"))))
    total = max(c["samples"], 1)
    rows.append(("all", str(c["episodes"]), str(sum(s.get("crashed_episodes", 0) for s in c["per_scene"].values())),
                 str(c["samples"]), *(str(c["per_split"][k]["samples"]) for k in SPLITS),
                 *(f"{c['per_level'][k]} ({100 * c['per_level'][k] / total:.0f}%)" for k in LEVELS),
                 str(c.get("speed_clamps", "-")), str(c.get("episodes_with_clamps", "-"))))
    lines = _table(header, rows)
    lines.append("")
    lines.append("agents per sample (median / p90 / share >= 8 / share > 12)")
    dist = agents_table(manifest)

    def cell(d: Mapping[str, Any]) -> str:
        if not d["n"]:
            return "-"
        return f"{d['median']:g} / {d['p90']:g} / {100 * d['share_ge_8']:.0f}% / {100 * d['share_gt_12']:.0f}%"

    lines += _table(("scene",) + LEVELS + ("all",),
                    [(name, *(cell(d[k]) for k in LEVELS + ("all",))) for name, d in dist.items()])
    lines.append(f"strong samples from {len(strong_scenes(manifest))} scenes: {', '.join(strong_scenes(manifest)) or '-'}")
    return "\n".join(lines)
