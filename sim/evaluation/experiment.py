"""The closed-loop experiment behind `pioformer run` and `pioformer compare`.

`run_grid` runs a task grid (sim/loop/runner.py) with every episode scored by
`episode_metrics`; `finish_run` then writes summary.json (every SUMMARY_COLUMNS estimate per
scenario and per interaction level, CLS included, collisions by type and comfort failures by check)
and the report.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from atomic_io import write_text_atomic
from sim.evaluation.aggregate import cell_entry, group_by, judged_episodes, void_counts
from sim.evaluation.experiment_file import Experiment, load_experiment
from sim.evaluation.metrics import episode_metrics
from sim.evaluation.score import add_scores
from sim.loop.run_dir import MAX_ATTEMPTS, SUMMARY_FILE, read_episodes, run_traffic_modes
from sim.loop.runner import Backend, EpisodeTask, run_tasks


def run_grid(tasks: list[EpisodeTask], out_dir: Path, workers: int = 1, backend: Backend = "local",
             progress: bool = True) -> tuple[int, int]:
    """Run the tasks not yet done in out_dir, each line with its episode_metrics; (ran, skipped)."""
    return run_tasks(tasks, out_dir, episode_metrics, workers=workers, backend=backend, progress=progress)


def all_failed(out_dir: Path, tasks: list[EpisodeTask]) -> str | None:
    """One line saying so if every episode of `tasks` failed (none finished without an error), else None."""
    wanted = {t.key for t in tasks}
    lines = [r for r in read_episodes(out_dir) if r["key"] in wanted]
    failed = [r for r in lines if r.get("error")]
    if not failed or len(failed) < len(lines):
        return None
    retried = sum(r["attempts"] < MAX_ATTEMPTS for r in failed)
    first = failed[0]
    return (f"all {len(failed)} episodes failed (first: {first['key']}: {first['error']}); "
            f"{retried} of them run again when the same command resumes {out_dir} "
            f"(at most {MAX_ATTEMPTS} attempts each)")


def write_summary(out_dir: Path, reference: str | None = None) -> Path:
    """summary.json: per (scenario, policy) and (level, policy), every SUMMARY_COLUMNS estimate, collisions
    by type and comfort failures by check (sim.evaluation.aggregate.cell_entry), CLS included;
    speed_clamps is the run's total of vehicles' would-be reversals (sim/scene/env.py); traffic the traffic
    modes its episodes ran with (sim/scene/traffic_mode.py); void counts per
    scenario the episodes left out because the ego crashed during the warm-up (aggregate.judged_episodes).
    CLS progress is measured against the `reference` policy (sim.evaluation.score.add_scores; None:
    the reference of the experiment file shipped with the package)."""
    reference = reference if reference is not None else load_experiment().reference
    lines = read_episodes(out_dir)
    finished = [r for r in lines if not r.get("error")]
    judged, void = judged_episodes(finished)
    rows = add_scores(judged, reference)
    summary: dict[str, Any] = {"episodes": len(rows), "failed": len(lines) - len(finished),
                               "void": void_counts(void),
                               "speed_clamps": sum(int(r.get("speed_clamps") or 0) for r in finished),
                               "traffic": sorted(run_traffic_modes(out_dir)),
                               "by_scenario": [], "by_level": []}
    for key, target in (("scenario", "by_scenario"), ("level", "by_level")):
        for (k, policy), group in sorted(group_by(rows, key, "policy").items(), key=lambda kv: str(kv[0])):
            summary[target].append({key: k, "policy": policy, **cell_entry(group)})
    path = out_dir / SUMMARY_FILE
    write_text_atomic(path, json.dumps(summary, indent=1, allow_nan=False))
    return path


def finish_run(out_dir: Path, gifs: bool, report: bool = True, experiment: Experiment | None = None) -> None:
    """summary.json and (unless `report` is False) the report of a run directory, paths printed;
    judged by `experiment` (default: the experiment file shipped with the package)."""
    experiment = experiment or load_experiment()
    summary = write_summary(out_dir, experiment.reference)
    print(f"summary: {summary}")
    if report:
        from sim.evaluation.report import build_report

        html = build_report(out_dir, gifs=gifs, experiment=experiment)
        print(f"report: {html} (Markdown: {html.with_suffix('.md')})")
