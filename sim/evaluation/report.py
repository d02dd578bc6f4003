"""A run's report rebuilt from its logs (HTML, self-contained, and a Markdown twin; `pioformer report DIR`).

A run directory (sim/loop/run_dir.py) holds `episodes.jsonl` (one summary line per finished episode, with
provenance), `logs/*.npz` (sim/loop/episode_log.py) and, once reported, `report.html`,
`report.md` and `report_files/` (plots and GIFs). Metrics are recomputed from the
logs, so a change in sim/evaluation/metrics.py shows in a rebuilt report without re-simulating.
"""
from __future__ import annotations

import base64
import html
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from scenarios import SCENARIOS, InteractionLevel
from sim.evaluation.aggregate import SUMMARY_COLUMNS, Estimate, group_by, mean, paired_differences, rate
from predictor.atomic_io import write_bytes_atomic, write_text_atomic
from sim.loop.run_dir import EPISODES_FILE, FILES_DIR, LOG_DIR, REPORT_HTML, REPORT_MD, read_episodes

#: The policy every other is compared to, paired by seed.
BASELINE_POLICY = "idm"
#: The policy the issue's targets are about, and its other reference.
MAIN_POLICY = "pioformer-planner"
CV_POLICY = "cv-planner"
#: Issue #5 targets.
ZERO_COLLISION_SCENARIOS = ("highway", "merge")
COMFORT_TARGET = 0.95
PROGRESS_TARGET = 0.90
LEVEL_ORDER = tuple(level.label for level in InteractionLevel)
#: Scenarios in catalogue order.
SCENARIO_ORDER = tuple(SCENARIOS)


def episode_rows(run_dir: Path, recompute: bool = True) -> list[dict[str, Any]]:
    """One flat row per episode: identity + provenance from episodes.jsonl, metrics from the log.

    Without episodes.jsonl, every log under `run_dir/logs` is an episode.
    """
    from sim.loop.episode_log import load_episode_log
    from sim.evaluation.metrics import episode_metrics

    lines = read_episodes(run_dir)
    if not lines:
        logs = sorted((run_dir / LOG_DIR).glob("*.npz")) if (run_dir / LOG_DIR).is_dir() else []
        lines = [{"log": str(p.relative_to(run_dir))} for p in logs]
    rows = []
    for line in lines:
        row = dict(line)
        log_rel = line.get("log")
        if recompute and log_rel and (run_dir / log_rel).is_file() and not line.get("error"):
            log = load_episode_log(run_dir / log_rel)
            for key in ("scenario", "policy", "seed", "level"):
                row.setdefault(key, log.meta.get(key))
            row.update(episode_metrics(log))
        rows.append(row)
    return rows


def _png_b64(fig) -> str:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()


@dataclass
class Figure:
    title: str
    file: str  # relative to the run directory
    data: bytes
    mime: str


def _bar_chart(rows: Sequence[Mapping[str, Any]], key: str, title: str, as_rate: bool, policies: list[str],
               scenarios: list[str]) -> bytes:
    import io

    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(max(5.0, 1.3 * len(scenarios)), 3.2))
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(policies))
    groups = group_by(rows, "scenario", "policy")
    for i, policy in enumerate(policies):
        vals, lo, hi = [], [], []
        for s in scenarios:
            g = groups.get((s, policy), [])
            est: Estimate = rate(r.get(key) for r in g) if as_rate else mean(r.get(key) for r in g)
            v = est.value if est.value is not None else np.nan
            vals.append(v)
            # Wilson bounds can sit a rounding error inside the rate: error bars are never negative.
            lo.append(max(0.0, v - est.low) if est.low is not None and np.isfinite(v) else 0.0)
            hi.append(max(0.0, est.high - v) if est.high is not None and np.isfinite(v) else 0.0)
        x = np.arange(len(scenarios)) + (i - (len(policies) - 1) / 2) * width
        ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=policy)
    ax.set_xticks(np.arange(len(scenarios)))
    ax.set_xticklabels(scenarios, fontsize=8)
    ax.set_title(title + " (95 % intervals)", fontsize=9)
    if as_rate:
        ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return buf.getvalue()


def _distribution(rows: Sequence[Mapping[str, Any]], key: str, title: str, policies: list[str]) -> bytes:
    import io

    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(5.0, 3.0))
    ax = fig.add_subplot(1, 1, 1)
    data, labels = [], []
    for p in policies:
        vals = [float(r[key]) for r in rows if r.get("policy") == p and r.get(key) is not None]
        if vals:
            data.append(vals)
            labels.append(f"{p}\n(n={len(vals)})")
    if data:
        ax.boxplot(data, showmeans=True)
        ax.set_xticks(np.arange(1, len(labels) + 1))
        ax.set_xticklabels(labels, fontsize=7)
    else:
        ax.text(0.5, 0.5, "no values", ha="center", va="center")
    ax.set_title(title + " (all scenarios)", fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return buf.getvalue()


def _ordered(values: Iterable[Any], order: Sequence[str] = ()) -> list:
    vals = list(dict.fromkeys(v for v in values if v is not None))
    return sorted(vals, key=lambda v: (order.index(v) if v in order else len(order), str(v)))


def _policy_order(policies: Iterable[str]) -> list[str]:
    from sim.loop.policies import POLICY_NAMES

    return _ordered(policies, POLICY_NAMES)


def choose_gif_episodes(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, Mapping[str, Any]]]:
    """(why, row) for the first collision, the worst comfort and one typical episode."""
    ok = [r for r in rows if r.get("log") and not r.get("error")]
    chosen: list[tuple[str, Mapping[str, Any]]] = []
    collided = [r for r in ok if r.get("ego_collision")]
    if collided:
        chosen.append(("first ego collision", collided[0]))
    comfort = [r for r in ok if r.get("comfort_worst_excess") is not None and r.get("comfortable") is False]
    if comfort:
        chosen.append(("worst comfort", max(comfort, key=lambda r: r["comfort_worst_excess"])))
    main = [r for r in ok if r.get("policy") == MAIN_POLICY] or [r for r in ok if r.get("policy") != BASELINE_POLICY] or ok
    taken = {r["log"] for _, r in chosen}
    with_progress = [r for r in main if r.get("progress_m") is not None and not r.get("ego_collision")
                     and r["log"] not in taken]
    if with_progress:
        med = float(np.median([r["progress_m"] for r in with_progress]))
        chosen.append(("typical (median progress)", min(with_progress, key=lambda r: abs(r["progress_m"] - med))))
    seen, out = set(), []
    for why, r in chosen:
        if r["log"] not in seen:
            seen.add(r["log"])
            out.append((why, r))
    return out


def target_checks(rows: Sequence[Mapping[str, Any]], policy: str = MAIN_POLICY) -> list[dict[str, Any]]:
    """Issue #5's targets for `policy` per scenario: met or missed, and by how much."""
    out: list[dict[str, Any]] = []
    groups = group_by(rows, "scenario", "policy")
    for scenario in _ordered((r.get("scenario") for r in rows), SCENARIO_ORDER):
        main = groups.get((scenario, policy))
        if not main:
            continue
        col = rate(r.get("ego_collision") for r in main)
        for ref in (BASELINE_POLICY, CV_POLICY):
            other = groups.get((scenario, ref)) if ref != policy else None
            if other:
                col_ref = rate(r.get("ego_collision") for r in other)
                if col.value is not None and col_ref.value is not None:
                    met = col.value <= col_ref.value
                    out.append({"scenario": scenario, "target": f"collisions <= {ref}",
                                "value": f"{col.value:.0%} vs {col_ref.value:.0%}", "met": met,
                                "miss": None if met else f"{col.value - col_ref.value:+.0%} points"})
        if scenario in ZERO_COLLISION_SCENARIOS and col.value is not None:
            met = col.value == 0
            out.append({"scenario": scenario, "target": "0 collisions", "value": f"{col.value:.0%} of {col.n}",
                        "met": met, "miss": None if met else f"{round(col.value * col.n)} episodes"})
        comf = rate(r.get("comfortable") for r in main)
        if comf.value is not None:
            met = comf.value >= COMFORT_TARGET
            out.append({"scenario": scenario, "target": f"comfort >= {COMFORT_TARGET:.0%}", "value": f"{comf.value:.0%}",
                        "met": met, "miss": None if met else f"{comf.value - COMFORT_TARGET:+.0%} points"})
        base = groups.get((scenario, BASELINE_POLICY))
        if base:
            pm, pb = mean(r.get("progress_m") for r in main), mean(r.get("progress_m") for r in base)
            if pm.value is not None and pb.value:
                ratio = pm.value / pb.value
                met = ratio >= PROGRESS_TARGET
                out.append({"scenario": scenario, "target": f"progress >= {PROGRESS_TARGET:.0%} of idm",
                            "value": f"{ratio:.0%}", "met": met,
                            "miss": None if met else f"{ratio - PROGRESS_TARGET:+.0%} points"})
    return out


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> tuple[str, str]:
    """(html, markdown) of one table."""
    h = "<table><thead><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in header) + "</tr></thead><tbody>"
    h += "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>" for row in body)
    h += "</tbody></table>"
    md = "| " + " | ".join(header) + " |\n|" + "---|" * len(header) + "\n"
    md += "".join("| " + " | ".join(str(c).replace("|", "/") for c in row) + " |\n" for row in body)
    return h, md


def _summary_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str]) -> tuple[str, str]:
    header = [key, "policy", "episodes"] + [c.title for c in SUMMARY_COLUMNS]
    body = []
    groups = group_by(rows, key, "policy")
    for k in _ordered((r.get(key) for r in rows), order):
        for p in _policy_order(r.get("policy") for r in rows):
            g = groups.get((k, p))
            if g:
                body.append([str(k), p, str(len(g))] + [c.cell(g) for c in SUMMARY_COLUMNS])
    return _table(header, body)


def _paired_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str]) -> tuple[str, str] | None:
    policies = [p for p in _policy_order(r.get("policy") for r in rows) if p != BASELINE_POLICY]
    if BASELINE_POLICY not in {r.get("policy") for r in rows} or not policies:
        return None
    body = []
    fmt = {"ego_collision": ("{:+.0f}", 100.0, " pts"), "comfortable": ("{:+.0f}", 100.0, " pts"),
           "offroad": ("{:+.0f}", 100.0, " pts")}
    header = None
    for k in _ordered((r.get(key) for r in rows), order):
        sub = [r for r in rows if r.get(key) == k]
        for p in policies:
            diffs = paired_differences(sub, p, BASELINE_POLICY)
            if header is None:
                header = [key, f"policy - {BASELINE_POLICY}", "paired seeds"] + [f"d {d.metric}" for d in diffs]
            n = max(d.estimate.n + d.estimate.missing for d in diffs)
            if n == 0:
                continue
            body.append([str(k), p, str(n)] + [
                d.estimate.format(*fmt.get(d.metric, ("{:+.2f}", 1.0, ""))) for d in diffs
            ])
    if not body:
        return None
    return _table(header, body)


HTML_STYLE = """
body{font-family:sans-serif;margin:1.5em;max-width:1400px}
table{border-collapse:collapse;margin:0.5em 0 1.5em 0;font-size:12px}
th,td{border:1px solid #ccc;padding:3px 6px;text-align:left}
th{background:#eee} .met{color:#060} .missed{color:#a00;font-weight:bold}
img{margin:4px;border:1px solid #ddd} figure{display:inline-block;margin:4px}
figcaption{font-size:12px}
"""


def _html_figure(fig) -> str:
    """A figure embedded in the page as base64, with its title as alt text and caption."""
    b64 = base64.b64encode(fig.data).decode()
    title = html.escape(fig.title)
    return f"<figure><img alt='{title}' src='data:{fig.mime};base64,{b64}'><figcaption>{title}</figcaption></figure>"


def build_report(run_dir: str | Path, gifs: bool = True, max_gifs: int = 3) -> Path:
    """Write run_dir/report.html (self-contained) and report.md; returns the HTML path."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {run_dir} does not exist; `pioformer run --out {run_dir}` makes one")
    rows = episode_rows(run_dir)
    if not rows:
        raise FileNotFoundError(
            f"{run_dir} has no {EPISODES_FILE} and no {LOG_DIR}/*.npz; run `pioformer run --out {run_dir}` first"
        )
    files_dir = run_dir / FILES_DIR
    files_dir.mkdir(exist_ok=True)
    ok_rows = [r for r in rows if not r.get("error")]
    failed = [r for r in rows if r.get("error")]
    policies = _policy_order(r.get("policy") for r in ok_rows)
    scenarios = _ordered((r.get("scenario") for r in ok_rows), SCENARIO_ORDER)

    figures: list[Figure] = []
    for key, title, as_rate in (
        ("ego_collision", "ego collision rate", True),
        ("comfortable", "comfort pass rate", True),
        ("progress_m", "progress along the route [m]", False),
        ("mean_speed_mps", "mean speed [m/s]", False),
        ("min_ttc_s", "min TTC [s] (3 s = none within horizon)", False),
        ("pred_min_fde_m", "online prediction minFDE [m]", False),
    ):
        figures.append(Figure(title, f"{FILES_DIR}/bar_{key}.png",
                              _bar_chart(ok_rows, key, title, as_rate, policies, scenarios), "image/png"))
    for key, title in (("min_ttc_s", "min TTC [s]"), ("progress_m", "progress [m]"),
                       ("time_plan_mean_ms", "planner time per step [ms]")):
        figures.append(Figure(title + " distribution", f"{FILES_DIR}/dist_{key}.png",
                              _distribution(ok_rows, key, title, policies), "image/png"))
    gif_figures: list[Figure] = []
    if gifs:
        from sim.loop.episode_log import load_episode_log
        from sim.evaluation.render import write_gif

        for why, r in choose_gif_episodes(ok_rows)[:max_gifs]:
            log_path = run_dir / r["log"]
            if not log_path.is_file():
                continue
            name = Path(r["log"]).stem
            gif = write_gif(load_episode_log(log_path), files_dir / f"{name}.gif")
            gif_figures.append(Figure(f"{why}: {r.get('scenario')} / {r.get('policy')} / seed {r.get('seed')}",
                                      f"{FILES_DIR}/{gif.name}", gif.read_bytes(), "image/gif"))
    for fig in figures:
        write_bytes_atomic(run_dir / fig.file, fig.data)

    provenance = next((r.get("provenance") for r in ok_rows if r.get("provenance")), None)
    sections: list[tuple[str, str, str]] = []  # (title, html, markdown)
    intro = (f"{len(ok_rows)} episodes ({len(failed)} failed) of {len(scenarios)} scenarios x "
             f"{len(policies)} policies: {', '.join(policies)}. Intervals are 95 % (Wilson for rates, "
             f"Student t for means); n/a = not computable, with the count of such episodes.")
    sections.append(("Run", f"<p>{html.escape(intro)}</p>", intro + "\n"))
    target_policy = MAIN_POLICY if MAIN_POLICY in policies else (CV_POLICY if CV_POLICY in policies else None)
    checks = target_checks(ok_rows, target_policy) if target_policy else []
    if checks:
        body = [[c["scenario"], c["target"], c["value"], "met" if c["met"] else "MISSED", c["miss"] or ""] for c in checks]
        h, md = _table(["scenario", f"target ({target_policy})", "value", "status", "missed by"], body)
        h = h.replace("<td>MISSED</td>", '<td class="missed">MISSED</td>').replace("<td>met</td>", '<td class="met">met</td>')
        if target_policy != MAIN_POLICY:
            note = (f"The targets of issue #5 are for {MAIN_POLICY}, which this run does not include; "
                    f"they are applied to {target_policy} for reference.")
            h, md = f"<p>{html.escape(note)}</p>" + h, note + "\n\n" + md
        sections.append(("Targets", h, md))
    for key, title, order in (("scenario", "Per scenario", SCENARIO_ORDER), ("level", "Per interaction level", LEVEL_ORDER)):
        h, md = _summary_table(ok_rows, key, order)
        sections.append((title, h, md))
        paired = _paired_table(ok_rows, key, order)
        if paired:
            sections.append((f"{title}: difference to {BASELINE_POLICY}, paired by seed", *paired))
    fb_rows = [r for r in ok_rows if r.get("planner_fallbacks") or r.get("solver_errors")]
    if fb_rows:
        body = [[r.get("scenario"), r.get("policy"), r.get("seed"), r.get("planner_fallbacks"),
                 r.get("solver_errors", 0), json.dumps(r.get("planner_fallback_reasons", {}))] for r in fb_rows]
        sections.append(("Planner fallbacks (the episode went on with the fallback plan)",
                          *_table(["scenario", "policy", "seed", "fallback steps", "solver errors", "reasons"], body)))
    if failed:
        body = [[r.get("scenario"), r.get("policy"), r.get("seed"), r.get("error")] for r in failed]
        sections.append(("Failed episodes", *_table(["scenario", "policy", "seed", "error"], body)))
    bg = sum(int(r.get("background_crash_events") or 0) for r in ok_rows)
    note = (f"Background crashes (vehicles other than the ego crashing into each other): {bg} events over "
            f"{len(ok_rows)} episodes; reported, not charged to any policy.")
    sections.append(("Background traffic", f"<p>{html.escape(note)}</p>", note + "\n"))

    html_parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>Pioformer-Sim report: {html.escape(run_dir.name)}"
                  f"</title><style>{HTML_STYLE}</style></head><body><h1>Pioformer-Sim closed-loop report</h1>"]
    md_parts = ["# Pioformer-Sim closed-loop report\n"]
    for title, h, md in sections:
        html_parts.append(f"<h2>{html.escape(title)}</h2>{h}")
        md_parts.append(f"\n## {title}\n\n{md}")
    html_parts.append("<h2>Charts</h2>")
    md_parts.append("\n## Charts\n\n")
    for fig in figures:
        html_parts.append(_html_figure(fig))
        md_parts.append(f"![{fig.title}]({fig.file})\n")
    if gif_figures:
        html_parts.append("<h2>Episodes</h2><p>Red: ego; blue: traffic; grey: crashed; purple: predicted modes "
                          "(opacity = probability); green: the ego's plan; orange: the route.</p>")
        md_parts.append("\n## Episodes\n\n")
        for fig in gif_figures:
            html_parts.append(_html_figure(fig))
            md_parts.append(f"![{fig.title}]({fig.file})\n\n{fig.title}\n\n")
    if provenance:
        prov = json.dumps(provenance, indent=1, sort_keys=True)
        html_parts.append(f"<h2>Provenance</h2><pre>{html.escape(prov)}</pre>")
        md_parts.append(f"\n## Provenance\n\n```json\n{prov}\n```\n")
    html_parts.append("</body></html>")

    out_html, out_md = run_dir / REPORT_HTML, run_dir / REPORT_MD
    for path, text in ((out_html, "".join(html_parts)), (out_md, "".join(md_parts))):
        write_text_atomic(path, text)
    return out_html
