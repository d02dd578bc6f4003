"""A dataset manifest's sample counts per scene, split and interaction level, as a table."""
from __future__ import annotations

from typing import Any, Mapping

from scenarios import InteractionLevel
from sim.data.dataset import SPLITS

LEVELS = tuple(level.label for level in InteractionLevel)


def format_stats(manifest: Mapping[str, Any]) -> str:
    """A plain-text table of a manifest's counts (per scene: episodes, samples, split, level)."""
    c = manifest["counts"]
    header = ("scene", "episodes", "crashed", "samples") + SPLITS + LEVELS
    rows = []
    for name, s in c["per_scene"].items():
        total = max(s["samples"], 1)
        rows.append((name, str(s["episodes"]), str(s.get("crashed_episodes", "-")), str(s["samples"]),
                     *(str(s["splits"][k]) for k in SPLITS),
                     *(f"{s['levels'][k]} ({100 * s['levels'][k] / total:.0f}%)" for k in LEVELS)))
    total = max(c["samples"], 1)
    rows.append(("all", str(c["episodes"]), str(sum(s.get("crashed_episodes", 0) for s in c["per_scene"].values())),
                 str(c["samples"]), *(str(c["per_split"][k]["samples"]) for k in SPLITS),
                 *(f"{c['per_level'][k]} ({100 * c['per_level'][k] / total:.0f}%)" for k in LEVELS)))
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths)), "  ".join("-" * w for w in widths)]
    lines += ["  ".join(v.ljust(w) for v, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)
