"""A run's report rebuilt from its logs (HTML, self-contained, and a Markdown twin; `pioformer report DIR`).

A run directory (sim/loop/run_dir.py) holds `episodes.jsonl` (one summary line per finished episode, with
provenance), `logs/*.npz` (sim/loop/episode_log.py) and, once reported, `report.html`,
`report.md` and `report_files/` (plots and GIFs). Metrics are recomputed from the
logs, so a change in sim/evaluation/metrics.py shows in a rebuilt report without re-simulating.
"""
from __future__ import annotations

import io
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from scenarios import SCENARIOS, InteractionLevel
from sim.evaluation import verdicts
from sim.evaluation.aggregate import (SUMMARY_COLUMNS, Estimate, bootstrap_mean, collision_type_counts,
                                      comfort_failure_counts, group_by, judged_episodes, mean, paired_differences,
                                      rate, void_counts)
from atomic_io import write_bytes_atomic, write_text_atomic
from sim.evaluation.collisions import COLLISION_TYPES
from sim.evaluation.document import (Cell, Figure, Gallery, Paragraph, Preformatted, Section, Table, render_html,
                                     render_markdown)
from sim.loop.comfort import COMFORT_CHECKS
from sim.evaluation.statistics import CONFIRMED, MET, MISSED
from sim.evaluation.score import BEST_ON_SEED, REFERENCE_POLICY, add_scores
from sim.loop.run_dir import EPISODES_FILE, FILES_DIR, LOG_DIR, REPORT_HTML, REPORT_MD, read_episodes

#: The policy every other is compared to, paired by seed.
BASELINE_POLICY = "idm"
#: The policy the targets are about, and its other reference.
MAIN_POLICY = "pioformer-planner"
CV_POLICY = "cv-planner"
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


def _png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return buf.getvalue()


def _bar_chart(rows: Sequence[Mapping[str, Any]], key: str, title: str, as_rate: bool, policies: list[str],
               scenarios: list[str], by: str = "scenario", scale: float = 1.0) -> bytes:
    """Bars of `key` per `by` group (scenarios or levels, in `scenarios`) and policy, with 95 % intervals."""
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(max(5.0, 1.3 * len(scenarios)), 3.2))
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(policies))
    groups = group_by(rows, by, "policy")
    for i, policy in enumerate(policies):
        vals, lo, hi = [], [], []
        for s in scenarios:
            g = groups.get((s, policy), [])
            est: Estimate = (rate if as_rate else bootstrap_mean if key == "cls" else mean)(r.get(key) for r in g)
            v = est.value * scale if est.value is not None else np.nan
            vals.append(v)
            # Wilson bounds can sit a rounding error inside the rate: error bars are never negative.
            lo.append(max(0.0, v - est.low * scale) if est.low is not None and np.isfinite(v) else 0.0)
            hi.append(max(0.0, est.high * scale - v) if est.high is not None and np.isfinite(v) else 0.0)
        x = np.arange(len(scenarios)) + (i - (len(policies) - 1) / 2) * width
        ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=policy)
    ax.set_xticks(np.arange(len(scenarios)))
    ax.set_xticklabels(scenarios, fontsize=8)
    ax.set_title(title + " (95 % intervals)", fontsize=9)
    if as_rate:
        ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7)
    return _png_bytes(fig)


def _distribution(rows: Sequence[Mapping[str, Any]], key: str, title: str, policies: list[str]) -> bytes:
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
    return _png_bytes(fig)


def _ordered(values: Iterable[Any], order: Sequence[str] = ()) -> list:
    vals = list(dict.fromkeys(v for v in values if v is not None))
    return sorted(vals, key=lambda v: (order.index(v) if v in order else len(order), str(v)))


def _policy_order(policies: Iterable[str]) -> list[str]:
    from sim.loop.registry import POLICY_NAMES

    return _ordered(policies, POLICY_NAMES)


#: Episodes tried per GIF where the chosen one has no log and does not re-simulate (a run from
#: another machine: torch's CPU kernels round differently between CPUs, and a closed loop can
#: carry a last-bit difference into the driving).
GIF_CANDIDATES = 3


def gif_candidates(rows: Sequence[Mapping[str, Any]]) -> list[tuple[str, list[Mapping[str, Any]]]]:
    """(why, candidates best first) per scenario: the at-fault collisions, the worst comfort and one
    typical episode; the report draws the first candidate it has the log of or can re-simulate.

    "First" is the lowest seed (then policy order), so the choice does not depend on the order
    episodes finished in; the typical one is the main policy's (else any planner's) collision-free
    episode closest to the median progress, other than the first at-fault and worst-comfort ones.
    """
    ok = [r for r in rows if r.get("log") and not r.get("error")]
    order = {p: i for i, p in enumerate(_policy_order(r.get("policy") for r in ok))}
    out: list[tuple[str, list[Mapping[str, Any]]]] = []
    for scenario in _ordered((r.get("scenario") for r in ok), SCENARIO_ORDER) or [None]:
        group = sorted((r for r in ok if r.get("scenario") == scenario),
                       key=lambda r: (r.get("seed") if isinstance(r.get("seed"), int) else 0,
                                      order.get(r.get("policy"), 0)))
        chosen: list[tuple[str, list[Mapping[str, Any]]]] = []
        at_fault = [r for r in group if r.get("at_fault_collision")]
        if at_fault:
            chosen.append(("first at-fault collision", at_fault))
        comfort = [r for r in group if r.get("comfort_worst_excess") is not None and r.get("comfortable") is False]
        if comfort:
            chosen.append(("worst comfort", sorted(comfort, key=lambda r: -r["comfort_worst_excess"])))
        main = ([r for r in group if r.get("policy") == MAIN_POLICY]
                or [r for r in group if r.get("policy") != BASELINE_POLICY] or group)
        taken = {candidates[0]["log"] for _, candidates in chosen}
        with_progress = [r for r in main if r.get("progress_m") is not None and not r.get("ego_collision")
                         and r["log"] not in taken]
        if with_progress:
            med = float(np.median([r["progress_m"] for r in with_progress]))
            chosen.append(("typical (median progress)", sorted(with_progress, key=lambda r: abs(r["progress_m"] - med))))
        out += chosen
    return out


def _summary_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str]) -> Table:
    """Every SUMMARY_COLUMNS cell, and the headroom captured where the run has cv-planner and oracle-planner."""
    policies = _policy_order(r.get("policy") for r in rows)
    with_headroom = {verdicts.CV_POLICY, verdicts.ORACLE_POLICY} <= set(policies)
    header = [key, "policy", "episodes"] + [c.title for c in SUMMARY_COLUMNS]
    if with_headroom:
        header += [f"headroom captured: {m}" for m, _ in verdicts.HEADROOM_METRICS]
    body = []
    groups = group_by(rows, key, "policy")
    for k in _ordered((r.get(key) for r in rows), order):
        sub = [r for r in rows if r.get(key) == k]
        for p in policies:
            g = groups.get((k, p))
            if g:
                line = [str(k), p, str(len(g))] + [c.cell(g) for c in SUMMARY_COLUMNS]
                if with_headroom:
                    h = verdicts.headroom(sub, p) or {}
                    line += [verdicts.format_headroom(h.get(m)) if h else "" for m, _ in verdicts.HEADROOM_METRICS]
                body.append(line)
    return Table.of(header, body)


def _counts_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    """Per scenario and policy: collisions by nuPlan type (at fault in brackets) and comfort failures by check."""
    header = (["scenario", "policy", "episodes"] + [f"{t} (at fault)" for t in COLLISION_TYPES]
              + [f"comfort fails: {c}" for c in COMFORT_CHECKS])
    body = []
    groups = group_by(rows, "scenario", "policy")
    for k in _ordered((r.get("scenario") for r in rows), SCENARIO_ORDER):
        for p in _policy_order(r.get("policy") for r in rows):
            g = groups.get((k, p))
            if g:
                every, fault = collision_type_counts(g), collision_type_counts(g, "at_fault_collision_types")
                body.append([str(k), p, str(len(g))] + [f"{every[t]} ({fault[t]})" for t in COLLISION_TYPES]
                            + [str(v) for v in comfort_failure_counts(g).values()])
    return Table.of(header, body)


def _primary_section(rows: Sequence[Mapping[str, Any]]) -> Section | None:
    """The primary comparisons of every scenario (sim/evaluation/verdicts.py), declared in an intro."""
    body = []
    for scenario in _ordered((r.get("scenario") for r in rows), SCENARIO_ORDER):
        for c in verdicts.primary_comparisons([r for r in rows if r.get("scenario") == scenario]):
            unit = " pts" if "discordant" in c else ""  # rates and CLS both x100
            extra = f" (discordant {c['discordant'][0]} / {c['discordant'][1]})" if "discordant" in c else ""
            body.append([scenario, f"{c['policy']} - {c['versus']}", c["metric"], str(c["paired_seeds"]),
                         f"{c['difference'] * 100:+.1f}{unit} [{c['low'] * 100:+.1f}, {c['high'] * 100:+.1f}]",
                         c["test"] + extra, f"{c['p']:.3g}", f"{c['p_holm']:.3g}"])
    if not body:
        return None
    opponents = ", ".join(verdicts.PRIMARY_OPPONENTS)
    intro = (f"Declared before the run: {verdicts.PRIMARY_POLICY} against each of {opponents} present in the run, "
             f"on the at-fault collision rate (exact McNemar test on the seeds where only one of the two collided) "
             f"and on CLS (Wilcoxon signed-rank test). Every pair shares the scenario and seed. The p-values of "
             f"one scenario form one family, corrected with Holm's method; differences are the first policy minus "
             f"the second (rates and CLS in points) with 95 % paired-bootstrap intervals. Every other pair of "
             f"policies is in comparison.json, uncorrected.")
    header = ["scenario", "comparison", "metric", "paired seeds", "difference [95 %]", "test", "p", "p (Holm)"]
    return Section("Primary comparisons", (Paragraph(intro), Table.of(header, body)))


def _paired_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str]) -> Table | None:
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
    return Table.of(header, body)


#: Bar charts per scenario: (metric key, title, is a rate).
BAR_CHARTS = (
    ("ego_collision", "ego collision rate", True),
    ("at_fault_collision", "at-fault collision rate", True),
    ("comfortable", "comfort pass rate", True),
    ("progress_m", "progress along the route [m]", False),
    ("mean_speed_mps", "mean speed [m/s]", False),
    ("min_ttc_s", "min TTC [s] (3 s = none within horizon)", False),
    ("pred_min_fde_m", "online prediction minFDE [m]", False),
)
#: Distributions over all scenarios: (metric key, title).
DISTRIBUTIONS = (("min_ttc_s", "min TTC [s]"), ("progress_m", "progress [m]"),
                 ("time_plan_mean_ms", "planner time per step [ms]"))
REPORT_HEADING = "Pioformer-Sim closed-loop report"
GIF_LEGEND = ("Red: ego; blue: traffic; grey: crashed; purple: predicted modes "
              "(opacity = probability); green: the ego's plan; orange: the route.")
#: Verdict cells of a target check (sim/evaluation/statistics.py verdict), marked for the HTML page.
VERDICT_CELLS = {v: Cell(v, css="missed" if v == MISSED else "met") for v in (CONFIRMED, MET, MISSED)}


def _charts(rows: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str]) -> list[Figure]:
    """The bar charts and distributions (PNG) of the report: collisions per interaction level, CLS and
    BAR_CHARTS per scenario, DISTRIBUTIONS over all scenarios."""
    levels = _ordered((r.get("level") for r in rows), LEVEL_ORDER)
    figures = [
        Figure("ego collision rate per interaction level", f"{FILES_DIR}/bar_ego_collision_by_level.png",
               _bar_chart(rows, "ego_collision", "ego collision rate per interaction level", True, policies, levels,
                          by="level"), "image/png"),
        Figure("CLS x100", f"{FILES_DIR}/bar_cls.png",
               _bar_chart(rows, "cls", "closed-loop score x100", False, policies, scenarios, scale=100.0), "image/png"),
    ]
    figures += [Figure(title, f"{FILES_DIR}/bar_{key}.png", _bar_chart(rows, key, title, as_rate, policies, scenarios),
                      "image/png") for key, title, as_rate in BAR_CHARTS]
    figures += [Figure(title + " distribution", f"{FILES_DIR}/dist_{key}.png",
                       _distribution(rows, key, title, policies), "image/png") for key, title in DISTRIBUTIONS]
    return figures


def _gifs(run_dir: Path, rows: Sequence[Mapping[str, Any]], max_gifs: int | None) -> list[Figure]:
    """GIFs of the episodes `gif_candidates` picks (3 per scenario unless `max_gifs` limits them),
    written into FILES_DIR. An episode without its log is re-simulated from its seed; one that does
    not reproduce its line is named on stderr and the figure's next candidate is tried
    (GIF_CANDIDATES in all), the caption saying which seeds did not reproduce."""
    from sim.evaluation.render import write_gif
    from sim.loop.episode_log import load_episode_log

    out, drawn = [], set()
    for why, candidates in gif_candidates(rows):
        if max_gifs is not None and len(out) >= max_gifs:
            break
        if candidates[0]["log"] in drawn:  # the same episode as an earlier figure of the scenario
            continue
        skipped: list[str] = []
        for r in [c for c in candidates if c["log"] not in drawn][:GIF_CANDIDATES]:
            log_path = run_dir / r["log"]
            notes = []
            if not log_path.is_file():  # a run kept as episodes.jsonl alone: re-run the episode from its seed
                from sim.evaluation.resimulate import NotReproduced, resimulate_episode

                try:
                    resimulate_episode(r).save(log_path)
                except NotReproduced as exc:
                    print(f"warning: no GIF for {r['log']}: {exc}", file=sys.stderr)
                    skipped.append(f"{r.get('policy')} / seed {r.get('seed')}")
                    continue
                notes.append("re-simulated from its seed")
            if skipped:
                notes.append(f"{', '.join(skipped)} did not reproduce on this machine")
            note = f" ({'; '.join(notes)})" if notes else ""
            gif = write_gif(load_episode_log(log_path), run_dir / FILES_DIR / f"{Path(r['log']).stem}.gif")
            out.append(Figure(f"{why}: {r.get('scenario')} / {r.get('policy')} / seed {r.get('seed')}{note}",
                              f"{FILES_DIR}/{gif.name}", gif.read_bytes(), "image/gif"))
            drawn.add(r["log"])
            break
    return out


def _targets_section(rows: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str]) -> Section | None:
    target_policy = MAIN_POLICY if MAIN_POLICY in policies else (CV_POLICY if CV_POLICY in policies else None)
    checks = verdicts.target_verdicts(rows, scenarios, target_policy) if target_policy else []
    if not checks:
        return None
    body = [[c["scenario"], c["target"], c["value"], c["interval"], VERDICT_CELLS[c["verdict"]], c["miss"] or ""]
            for c in checks]
    note = ("Verdicts: confirmed = the 95 % interval's far end meets the target too; met = only the point "
            "estimate does; missed = the point estimate does not. A zero target can be met, never confirmed.")
    if target_policy != MAIN_POLICY:
        note += (f" The targets are set for {MAIN_POLICY}, which this run does not include; "
                 f"they are applied to {target_policy} for reference.")
    header = ["scenario", f"target ({target_policy})", "value", "95 % interval", "verdict", "missed by"]
    return Section("Targets", (Paragraph(note), Table.of(header, body)))


def _seed_note(ok_rows: Sequence[Mapping[str, Any]], policies: list[str]) -> str:
    """The seeds and episodes a scenario of each policy; one sentence when every policy has the same."""
    def cells(policy: str) -> str:
        rows = [r for r in ok_rows if r.get("policy") == policy and isinstance(r.get("seed"), int)]
        if not rows:
            return ""
        seeds = sorted({r["seed"] for r in rows})
        per_scenario = sorted(Counter(r.get("scenario") for r in rows).values())
        count = (f"{per_scenario[0]}" if per_scenario[0] == per_scenario[-1]
                 else f"{per_scenario[0]}-{per_scenario[-1]}")
        return f"seeds {seeds[0]}-{seeds[-1]}, {count} episodes a scenario"

    described = {p: d for p in policies if (d := cells(p))}
    if not described:
        return ""
    if len(set(described.values())) == 1:
        return f" {next(iter(described.values())).capitalize()}."
    return " " + "; ".join(f"{p}: {d}" for p, d in described.items()) + "."


def _run_intro(ok_rows: Sequence[Mapping[str, Any]], failed: Sequence[Mapping[str, Any]],
               void: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str]) -> str:
    """What the run holds, its seeds, how intervals, collisions and CLS are computed."""
    references = sorted({str(r.get("cls_reference")) for r in ok_rows if r.get("cls_reference")})
    reference_note = (f"progress is measured against {REFERENCE_POLICY} (highway-env's IDM/MOBIL ego) on the same "
                      f"scenario and seed" if references == [REFERENCE_POLICY] else
                      f"progress is measured against {REFERENCE_POLICY} on the same scenario and seed where the run "
                      f"has it, else against the policy with the most progress on that seed ({BEST_ON_SEED})")
    seed_note = _seed_note(ok_rows, policies)
    if void:
        where = ", ".join(f"{s} {n}" for s, n in sorted(void_counts(void).items()))
        seed_note += (f" {len(void)} further episodes are void and left out of every table: the ego crashed during "
                      f"the warm-up, while highway-env's IDM drove it, so no policy was judged ({where}).")
    return (f"{len(ok_rows)} episodes ({len(failed)} failed) of {len(scenarios)} scenarios x "
            f"{len(policies)} policies: {', '.join(policies)}.{seed_note} Intervals are 95 % (Wilson for rates, "
            f"Student t for means, percentile bootstrap over episodes for CLS); n/a = not computable, with the "
            f"count of such episodes. Collisions and fault follow nuPlan's rules (the type from the states at "
            f"first contact; lateral touches are the ego's fault only while it straddles lanes or leaves the "
            f"drivable area). CLS is nuPlan's closed-loop score x100; there is no human expert here, so "
            f"{reference_note}.")


def _sections(ok_rows: Sequence[Mapping[str, Any]], failed: Sequence[Mapping[str, Any]],
              void: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str]) -> list[Section]:
    """The report's text and tables: run, targets, primary comparisons, per scenario / level (and
    paired), collisions by type and comfort failures by check, fallbacks, failures, background traffic."""
    sections = [Section("Run", (Paragraph(_run_intro(ok_rows, failed, void, policies, scenarios)),))]
    for section in (_targets_section(ok_rows, policies, scenarios), _primary_section(ok_rows)):
        if section:
            sections.append(section)
    for key, title, order in (("scenario", "Per scenario", SCENARIO_ORDER), ("level", "Per interaction level", LEVEL_ORDER)):
        sections.append(Section(title, (_summary_table(ok_rows, key, order),)))
        paired = _paired_table(ok_rows, key, order)
        if paired:
            sections.append(Section(f"{title}: difference to {BASELINE_POLICY}, paired by seed", (paired,)))
        if key == "scenario":
            sections.append(Section("Collisions by type and comfort failures by check", (_counts_table(ok_rows),)))
    fb_rows = [r for r in ok_rows if r.get("planner_fallbacks") or r.get("solver_errors")]
    if fb_rows:
        body = [[r.get("scenario"), r.get("policy"), r.get("seed"), r.get("planner_fallbacks"),
                 r.get("solver_errors", 0), json.dumps(r.get("planner_fallback_reasons", {}))] for r in fb_rows]
        sections.append(Section("Planner fallbacks (the episode went on with the fallback plan)", (
            Table.of(["scenario", "policy", "seed", "fallback steps", "solver errors", "reasons"], body),)))
    if failed:
        body = [[r.get("scenario"), r.get("policy"), r.get("seed"), r.get("error")] for r in failed]
        sections.append(Section("Failed episodes", (Table.of(["scenario", "policy", "seed", "error"], body),)))
    bg = sum(int(r.get("background_crash_events") or 0) for r in ok_rows)
    sections.append(Section("Background traffic", (Paragraph(
        f"Background crashes (vehicles other than the ego crashing into each other): {bg} events over "
        f"{len(ok_rows)} episodes; reported, not charged to any policy."),)))
    return sections


def build_report(run_dir: str | Path, gifs: bool = True, max_gifs: int | None = None) -> Path:
    """Write run_dir/report.html (self-contained) and report.md; returns the HTML path."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run directory {run_dir} does not exist; `pioformer run --out {run_dir}` makes one")
    rows = episode_rows(run_dir)
    if not rows:
        raise FileNotFoundError(
            f"{run_dir} has no {EPISODES_FILE} and no {LOG_DIR}/*.npz; run `pioformer run --out {run_dir}` first"
        )
    (run_dir / FILES_DIR).mkdir(exist_ok=True)
    judged, void = judged_episodes(r for r in rows if not r.get("error"))
    ok_rows = add_scores(judged)
    failed = [r for r in rows if r.get("error")]
    policies = _policy_order(r.get("policy") for r in ok_rows)
    scenarios = _ordered((r.get("scenario") for r in ok_rows), SCENARIO_ORDER)

    charts = _charts(ok_rows, policies, scenarios)
    gif_figures = _gifs(run_dir, ok_rows, max_gifs) if gifs else []
    for fig in charts:
        write_bytes_atomic(run_dir / fig.file, fig.data)

    sections = _sections(ok_rows, failed, void, policies, scenarios)
    sections.append(Section("Charts", (Gallery(tuple(charts)),)))
    if gif_figures:
        sections.append(Section("Episodes", (Gallery(tuple(gif_figures), legend=GIF_LEGEND, captions=True),)))
    provenance = next((r.get("provenance") for r in ok_rows if r.get("provenance")), None)
    if provenance:
        sections.append(Section("Provenance", (Preformatted(json.dumps(provenance, indent=1, sort_keys=True), "json"),)))

    out_html, out_md = run_dir / REPORT_HTML, run_dir / REPORT_MD
    write_text_atomic(out_html, render_html(f"Pioformer-Sim report: {run_dir.name}", REPORT_HEADING, sections))
    write_text_atomic(out_md, render_markdown(REPORT_HEADING, sections))
    return out_html
