"""A run's report rebuilt from its logs (HTML, self-contained, and a Markdown twin; `pioformer report DIR`).

A run directory (sim/loop/run_dir.py) holds `episodes.jsonl` (one summary line per finished episode, with
provenance), `logs/*.npz` (sim/loop/episode_log.py) and, once reported, `report.html`,
`report.md` and `report_files/` (plots and GIFs). Metrics are recomputed from the
logs, so a change in sim/evaluation/metrics.py shows in a rebuilt report without re-simulating.

The report opens with what the run says (sim/evaluation/findings.py: per interaction level, which
policy collides less, the headroom captured, the targets' verdicts), then the detail: the run, the
targets table, the primary comparisons, the tables per scenario and level, charts and GIFs. Which
policy is primary, its opponents, the progress reference, the headroom's floor and ceiling and the
targets come from the experiment file (sim/evaluation/experiment_file.py).
"""
from __future__ import annotations

import io
import json
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from scenarios import SCENARIOS, InteractionLevel
from sim.evaluation import findings, verdicts
from sim.evaluation.aggregate import (SUMMARY_COLUMNS, Estimate, bootstrap_mean, collision_line_counts,
                                      collision_type_counts, comfort_failure_counts, group_by, judged_episodes, mean,
                                      paired_differences, rate, void_counts)
from atomic_io import write_bytes_atomic, write_text_atomic
from sim.evaluation.collisions import COLLISION_LINE_LABELS, COLLISION_LINES
from sim.evaluation.document import (Cell, Figure, Gallery, Paragraph, Preformatted, Section, Table, render_html,
                                     render_markdown)
from sim.rules.comfort import COMFORT_CHECKS
from sim.evaluation.statistics import CONFIRMED, MET, MISSED
from sim.evaluation.experiment_file import Experiment, load_experiment
from sim.evaluation.progress_reference import FREE_FLOW
from sim.evaluation.score import BEST_ON_SEED, add_scores
from sim.loop.run_dir import EPISODES_FILE, FILES_DIR, LOG_DIR, REPORT_HTML, REPORT_MD, read_episodes
from sim.scene.traffic_mode import DEFAULT_TRAFFIC, TRAFFIC_MODE_MEANINGS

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


#: Charts: resolution and the smallest figure width (9 in x 100 dpi = 900 px, the legend included:
#: the layout is matplotlib's constrained one and the image is the whole figure).
CHART_DPI = 100
CHART_MIN_WIDTH_IN = 9.0
CHART_HEIGHT_IN = 3.6
#: Width per group of bars [in].
CHART_GROUP_WIDTH_IN = 1.5
#: A rate axis ends at the highest interval bound plus this share, rounded up to RATE_AXIS_STEP.
RATE_AXIS_MARGIN = 0.1
RATE_AXIS_STEP = 0.05


def rate_axis_top(highest: float) -> float:
    """The top of a rate chart's y axis: the highest bar or interval end plus RATE_AXIS_MARGIN of
    it, rounded up to RATE_AXIS_STEP, within [RATE_AXIS_STEP, 1] (rates under 0.25 get an axis
    under 0.3, not 0-1)."""
    steps = np.ceil(max(0.0, highest) * (1.0 + RATE_AXIS_MARGIN) / RATE_AXIS_STEP - 1e-9)
    return float(min(1.0, max(RATE_AXIS_STEP, steps * RATE_AXIS_STEP)))


def _png_bytes(fig) -> bytes:
    """A matplotlib figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=CHART_DPI)
    return buf.getvalue()


def _bar_values(groups: Mapping[tuple, list], policy: str, names: Sequence[str], key: str, as_rate: bool,
                scale: float) -> tuple[list[float], list[float], list[float]]:
    """(values, lower error, upper error) of one policy's bars, one per group name."""
    vals, lo, hi = [], [], []
    for s in names:
        g = groups.get((s, policy), [])
        est: Estimate = (rate if as_rate else bootstrap_mean if key == "cls" else mean)(r.get(key) for r in g)
        v = est.value * scale if est.value is not None else np.nan
        vals.append(v)
        # Wilson bounds can sit a rounding error inside the rate: error bars are never negative.
        lo.append(max(0.0, v - est.low * scale) if est.low is not None and np.isfinite(v) else 0.0)
        hi.append(max(0.0, est.high * scale - v) if est.high is not None and np.isfinite(v) else 0.0)
    return vals, lo, hi


def _bar_chart(rows: Sequence[Mapping[str, Any]], key: str, title: str, as_rate: bool, policies: list[str],
               scenarios: list[str], by: str = "scenario", scale: float = 1.0) -> bytes:
    """Bars of `key` per `by` group (scenarios or levels, in `scenarios`) and policy, with 95 % intervals;
    a rate's axis scaled to the data (rate_axis_top), the legend outside the axes, on the right."""
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(max(CHART_MIN_WIDTH_IN, CHART_GROUP_WIDTH_IN * len(scenarios)), CHART_HEIGHT_IN),
                    layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    width = 0.8 / max(1, len(policies))
    groups = group_by(rows, by, "policy")
    highest = 0.0
    for i, policy in enumerate(policies):
        vals, lo, hi = _bar_values(groups, policy, scenarios, key, as_rate, scale)
        tops = [v + h for v, h in zip(vals, hi) if np.isfinite(v)]
        highest = max([highest, *tops])
        x = np.arange(len(scenarios)) + (i - (len(policies) - 1) / 2) * width
        ax.bar(x, vals, width, yerr=[lo, hi], capsize=2, label=policy)
    ax.set_xticks(np.arange(len(scenarios)))
    ax.set_xticklabels(scenarios, fontsize=8)
    ax.set_title(title + " (95 % intervals)", fontsize=10)
    if as_rate:
        ax.set_ylim(0, rate_axis_top(highest))
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    return _png_bytes(fig)


def _distribution(rows: Sequence[Mapping[str, Any]], key: str, title: str, policies: list[str]) -> bytes:
    from matplotlib.figure import Figure as MplFigure

    fig = MplFigure(figsize=(CHART_MIN_WIDTH_IN, CHART_HEIGHT_IN), layout="constrained")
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
    ax.set_title(title + " (all scenarios)", fontsize=10)
    return _png_bytes(fig)


def _ordered(values: Iterable[Any], order: Sequence[str] = ()) -> list:
    vals = list(dict.fromkeys(v for v in values if v is not None))
    return sorted(vals, key=lambda v: (order.index(v) if v in order else len(order), str(v)))


def _policy_order(policies: Iterable[str]) -> list[str]:
    from sim.loop.policies.registry import POLICY_NAMES

    return _ordered(policies, POLICY_NAMES)


#: Episodes tried per GIF where the chosen one has no log and does not re-simulate (a run from
#: another machine: torch's CPU kernels round differently between CPUs, and a closed loop can
#: carry a last-bit difference into the driving).
GIF_CANDIDATES = 3


def gif_candidates(rows: Sequence[Mapping[str, Any]], experiment: Experiment | None = None
                   ) -> list[tuple[str, list[Mapping[str, Any]]]]:
    """(why, candidates best first) per scenario: the at-fault collisions, the worst comfort and one
    typical episode; the report draws the first candidate it has the log of or can re-simulate.

    "First" is the lowest seed (then policy order), so the choice does not depend on the order
    episodes finished in; the typical one is the experiment's primary policy's (else any but its
    reference's) collision-free episode closest to the median progress, other than the first
    at-fault and worst-comfort ones.
    """
    experiment = experiment or load_experiment()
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
        main = ([r for r in group if r.get("policy") == experiment.primary]
                or [r for r in group if r.get("policy") != experiment.reference] or group)
        taken = {candidates[0]["log"] for _, candidates in chosen}
        with_progress = [r for r in main if r.get("progress_m") is not None and not r.get("ego_collision")
                         and r["log"] not in taken]
        if with_progress:
            med = float(np.median([r["progress_m"] for r in with_progress]))
            chosen.append(("typical (median progress)", sorted(with_progress, key=lambda r: abs(r["progress_m"] - med))))
        out += chosen
    return out


def _summary_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str], experiment: Experiment) -> Table:
    """Every SUMMARY_COLUMNS cell, and the headroom captured where the run has the experiment's floor and ceiling."""
    policies = _policy_order(r.get("policy") for r in rows)
    with_headroom = {experiment.floor, experiment.ceiling} <= set(policies)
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
                    h = verdicts.headroom(sub, p, experiment) or {}
                    line += [verdicts.format_headroom(h.get(m), experiment.ceiling) if h else "" for m, _ in verdicts.HEADROOM_METRICS]
                body.append(line)
    return Table.of(header, body)


def _counts_table(rows: Sequence[Mapping[str, Any]]) -> Table:
    """Per scenario and policy: collisions by nuPlan type, a stopped ego's inside a junction on their own
    line (at fault in brackets), and comfort failures by check."""
    header = (["scenario", "policy", "episodes"] + [f"{COLLISION_LINE_LABELS.get(t, t)} (at fault)" for t in COLLISION_LINES]
              + [f"comfort fails: {c}" for c in COMFORT_CHECKS])
    body = []
    groups = group_by(rows, "scenario", "policy")
    for k in _ordered((r.get("scenario") for r in rows), SCENARIO_ORDER):
        for p in _policy_order(r.get("policy") for r in rows):
            g = groups.get((k, p))
            if g:
                every, fault = collision_line_counts(g), collision_type_counts(g, "at_fault_collision_types")
                body.append([str(k), p, str(len(g))] + [f"{every[t]} ({fault.get(t, 0)})" for t in COLLISION_LINES]
                            + [str(v) for v in comfort_failure_counts(g).values()])
    return Table.of(header, body)


def _primary_section(rows: Sequence[Mapping[str, Any]], experiment: Experiment) -> Section | None:
    """The primary comparisons of every scenario (sim/evaluation/verdicts.py), declared in an intro."""
    body = []
    for scenario in _ordered((r.get("scenario") for r in rows), SCENARIO_ORDER):
        for c in verdicts.primary_comparisons([r for r in rows if r.get("scenario") == scenario], experiment):
            unit = " pts" if "discordant" in c else ""  # rates and CLS both x100
            extra = f" (discordant {c['discordant'][0]} / {c['discordant'][1]})" if "discordant" in c else ""
            body.append([scenario, f"{c['policy']} - {c['versus']}", c["metric"], str(c["paired_seeds"]),
                         f"{c['difference'] * 100:+.1f}{unit} [{c['low'] * 100:+.1f}, {c['high'] * 100:+.1f}]",
                         c["test"] + extra, f"{c['p']:.3g}", f"{c['p_holm']:.3g}"])
    if not body:
        return None
    opponents = ", ".join(experiment.opponents)
    intro = (f"Declared before the run (the experiment file): {experiment.primary} against each of {opponents} present in the run, "
             f"on the at-fault collision rate (exact McNemar test on the seeds where only one of the two collided) "
             f"and on CLS (Wilcoxon signed-rank test). Every pair shares the scenario and seed. The p-values of "
             f"one scenario form one family, corrected with Holm's method; differences are the first policy minus "
             f"the second (rates and CLS in points) with 95 % paired-bootstrap intervals. Every other pair of "
             f"policies is in comparison.json, uncorrected.")
    header = ["scenario", "comparison", "metric", "paired seeds", "difference [95 %]", "test", "p", "p (Holm)"]
    return Section("Primary comparisons", (Paragraph(intro), Table.of(header, body)))


def _paired_table(rows: Sequence[Mapping[str, Any]], key: str, order: Sequence[str], baseline: str) -> Table | None:
    """Every policy's difference to `baseline`, paired by seed, per `key` group."""
    policies = [p for p in _policy_order(r.get("policy") for r in rows) if p != baseline]
    if baseline not in {r.get("policy") for r in rows} or not policies:
        return None
    body = []
    fmt = {"ego_collision": ("{:+.0f}", 100.0, " pts"), "comfortable": ("{:+.0f}", 100.0, " pts"),
           "offroad": ("{:+.0f}", 100.0, " pts")}
    header = None
    for k in _ordered((r.get(key) for r in rows), order):
        sub = [r for r in rows if r.get(key) == k]
        for p in policies:
            diffs = paired_differences(sub, p, baseline)
            if header is None:
                header = [key, f"policy - {baseline}", "paired seeds"] + [f"d {d.metric}" for d in diffs]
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


@dataclass(frozen=True)
class GifOptions:
    """Which episode GIFs the report draws: at most `max_gifs` (None: every one gif_candidates picks);
    with `keep`, an episode whose log is missing but whose GIF is already in FILES_DIR keeps that GIF
    instead of being re-simulated (a committed grid's report rebuilt for its text and charts)."""

    max_gifs: int | None = None
    keep: bool = False


def _draw_gif(run_dir: Path, row: Mapping[str, Any], keep: bool) -> tuple[Path | None, list[str]]:
    """(the GIF of one episode, notes for its caption); None where its log is missing and the episode
    does not reproduce its line from its seed (named on stderr), or, with `keep`, has no kept GIF."""
    from sim.evaluation.render import write_gif
    from sim.loop.episode_log import load_episode_log

    log_path = run_dir / row["log"]
    gif_path = run_dir / FILES_DIR / f"{Path(row['log']).stem}.gif"
    if not log_path.is_file() and keep:
        return (gif_path, ["its log is not kept; the GIF already in report_files/"]) if gif_path.is_file() else (None, [])
    notes = []
    if not log_path.is_file():  # a run kept as episodes.jsonl alone: re-run the episode from its seed
        from sim.evaluation.resimulate import NotReproduced, resimulate_episode

        try:
            resimulate_episode(row).save(log_path)
        except NotReproduced as exc:
            print(f"warning: no GIF for {row['log']}: {exc}", file=sys.stderr)
            return None, []
        notes.append("re-simulated from its seed")
    return write_gif(load_episode_log(log_path), gif_path), notes


def _gifs(run_dir: Path, rows: Sequence[Mapping[str, Any]], options: GifOptions, experiment: Experiment) -> list[Figure]:
    """GIFs of the episodes `gif_candidates` picks (3 per scenario unless `options.max_gifs` limits
    them), written into FILES_DIR. An episode without its log is re-simulated from its seed (or, with
    `options.keep`, keeps its GIF); one that does not reproduce its line is named on stderr and the
    figure's next candidate is tried (GIF_CANDIDATES in all), the caption saying which seeds did not
    reproduce."""
    out, drawn = [], set()
    for why, candidates in gif_candidates(rows, experiment):
        if options.max_gifs is not None and len(out) >= options.max_gifs:
            break
        if candidates[0]["log"] in drawn:  # the same episode as an earlier figure of the scenario
            continue
        skipped: list[str] = []
        for r in [c for c in candidates if c["log"] not in drawn][:GIF_CANDIDATES]:
            gif, notes = _draw_gif(run_dir, r, options.keep)
            if gif is None:
                skipped.append(f"{r.get('policy')} / seed {r.get('seed')}")
                continue
            if skipped:
                missing = "has no log or kept GIF here" if options.keep else "did not reproduce on this machine"
                notes.append(f"{', '.join(skipped)} {missing}")
            note = f" ({'; '.join(notes)})" if notes else ""
            out.append(Figure(f"{why}: {r.get('scenario')} / {r.get('policy')} / seed {r.get('seed')}{note}",
                              f"{FILES_DIR}/{gif.name}", gif.read_bytes(), "image/gif"))
            drawn.add(r["log"])
            break
    return out


def target_policy(policies: Sequence[str], experiment: Experiment) -> str | None:
    """The policy the targets are judged on: the experiment's primary, else (for reference) its floor."""
    return next((p for p in (experiment.primary, experiment.floor) if p in policies), None)


def _targets_section(checks: Sequence[Mapping[str, Any]], policy: str | None, experiment: Experiment) -> Section | None:
    """The targets' verdicts (sim.evaluation.verdicts.target_verdicts) as a table."""
    if not checks:
        return None
    body = [[c["scenario"], c["target"], c["value"], c["interval"], VERDICT_CELLS[c["verdict"]], c["miss"] or ""]
            for c in checks]
    note = ("The experiment file's targets. Verdicts: confirmed = the 95 % interval's far end meets the target "
            "too; met = only the point estimate does; missed = the point estimate does not. A zero target can be "
            "met, never confirmed.")
    if policy != experiment.primary:
        note += (f" The targets are set for {experiment.primary}, which this run does not include; "
                 f"they are applied to {policy} for reference.")
    header = ["scenario", f"target ({policy})", "value", "95 % interval", "verdict", "missed by"]
    return Section("Targets", (Paragraph(note), Table.of(header, body)))


def _findings_section(ok_rows: Sequence[Mapping[str, Any]], policy: str | None, checks: Sequence[Mapping[str, Any]],
                      experiment: Experiment) -> Section:
    """What the run says: one paragraph per interaction level, then the count of verdicts (sim/evaluation/findings.py)."""
    levels = _ordered((r.get("level") for r in ok_rows), LEVEL_ORDER)
    paragraphs = [findings.level_findings([r for r in ok_rows if r.get("level") == level], str(level), policy,
                                          experiment, checks) for level in levels]
    if policy is None:
        paragraphs.append(f"The run includes neither {experiment.primary} (the experiment's primary policy) nor "
                          f"{experiment.floor}: no primary comparison, headroom or target is judged.")
    elif checks:
        paragraphs.append(findings.verdict_count(checks, policy))
    return Section("Findings", tuple(Paragraph(p) for p in paragraphs if p))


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


def _traffic_note(rows: Sequence[Mapping[str, Any]]) -> str:
    """Which background traffic the episodes ran with (a line without "traffic" ran the default)."""
    modes = sorted({str(r.get("traffic") or DEFAULT_TRAFFIC) for r in rows}) or [DEFAULT_TRAFFIC]
    return " Background traffic: " + "; ".join(f"{m} ({TRAFFIC_MODE_MEANINGS.get(m, m)})" for m in modes) + "."


def _run_intro(ok_rows: Sequence[Mapping[str, Any]], failed: Sequence[Mapping[str, Any]],
               void: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str], reference: str) -> str:
    """What the run holds, its seeds, how intervals, collisions and CLS are computed."""
    references = sorted({str(r.get("cls_reference")) for r in ok_rows if r.get("cls_reference")})
    free_flow = (f"the {FREE_FLOW} progress along the route at the lanes' speed limits from the seed's "
                 f"takeover state, the same for every policy on a seed")
    legacy = (f"{reference} on the same scenario and seed where the run has it, else the policy with the most "
              f"progress on that seed ({BEST_ON_SEED})")
    if references == [FREE_FLOW]:
        reference_note = f"progress is measured against {free_flow}"
    elif FREE_FLOW in references:
        reference_note = (f"progress is measured against {free_flow}; episodes logged without it against "
                          f"{legacy}")
    else:
        reference_note = f"progress is measured against {legacy}"
    seed_note = _seed_note(ok_rows, policies)
    if void:
        where = ", ".join(f"{s} {n}" for s, n in sorted(void_counts(void).items()))
        seed_note += (f" {len(void)} further episodes are void and left out of every table: the ego crashed during "
                      f"the warm-up, while highway-env's IDM drove it, so no policy was judged ({where}).")
    return (f"{len(ok_rows)} episodes ({len(failed)} failed) of {len(scenarios)} scenarios x "
            f"{len(policies)} policies: {', '.join(policies)}.{_traffic_note(ok_rows)}{seed_note} Intervals are 95 % (Wilson for rates, "
            f"Student t for means, percentile bootstrap over episodes for CLS); n/a = not computable, with the "
            f"count of such episodes. Collisions and fault follow nuPlan's rules (the type from the states at "
            f"first contact; lateral touches are the ego's fault only while it straddles lanes or leaves the "
            f"drivable area). CLS is nuPlan's closed-loop score x100; there is no human expert here, so "
            f"{reference_note}.")


def _sections(ok_rows: Sequence[Mapping[str, Any]], failed: Sequence[Mapping[str, Any]],
              void: Sequence[Mapping[str, Any]], policies: list[str], scenarios: list[str],
              experiment: Experiment) -> list[Section]:
    """The report's text and tables: findings, run, targets, primary comparisons, per scenario / level
    (and paired), collisions by type and comfort failures by check, fallbacks, failures, background traffic."""
    policy = target_policy(policies, experiment)
    checks = verdicts.target_verdicts(ok_rows, scenarios, experiment, policy) if policy else []
    sections = [_findings_section(ok_rows, policy, checks, experiment),
                Section("Run", (Paragraph(_run_intro(ok_rows, failed, void, policies, scenarios,
                                                     experiment.reference)),))]
    for section in (_targets_section(checks, policy, experiment), _primary_section(ok_rows, experiment)):
        if section:
            sections.append(section)
    for key, title, order in (("scenario", "Per scenario", SCENARIO_ORDER), ("level", "Per interaction level", LEVEL_ORDER)):
        sections.append(Section(title, (_summary_table(ok_rows, key, order, experiment),)))
        paired = _paired_table(ok_rows, key, order, experiment.reference)
        if paired:
            sections.append(Section(f"{title}: difference to {experiment.reference}, paired by seed", (paired,)))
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


def build_report(run_dir: str | Path, gifs: bool = True, max_gifs: int | None = None,
                 experiment: Experiment | None = None, keep_gifs: bool = False) -> Path:
    """Write run_dir/report.html (self-contained) and report.md, judged by `experiment` (default: the
    experiment file shipped with the package); returns the HTML path. `max_gifs` and `keep_gifs`: GifOptions."""
    experiment = experiment or load_experiment()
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
    ok_rows = add_scores(judged, experiment.reference)
    failed = [r for r in rows if r.get("error")]
    policies = _policy_order(r.get("policy") for r in ok_rows)
    scenarios = _ordered((r.get("scenario") for r in ok_rows), SCENARIO_ORDER)

    charts = _charts(ok_rows, policies, scenarios)
    gif_figures = _gifs(run_dir, ok_rows, GifOptions(max_gifs, keep_gifs), experiment) if gifs else []
    for fig in charts:
        write_bytes_atomic(run_dir / fig.file, fig.data)

    sections = _sections(ok_rows, failed, void, policies, scenarios, experiment)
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
