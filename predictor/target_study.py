"""The classification-target study of `pioformer reproduce-predictor`: which target teaches mode
probabilities that mean something, at the study's budget.

One run per target (predictor.config.CLS_TARGETS) and seed: stage 3 trained from the seed's
`pioformer-64-s<k>` stage-2 checkpoint with that `--cls-target` (the regression winner is the
same for every target), its temperature fitted on the val split, then evaluated calibrated on
the val split (for the choice) and on the test split (for the table). The choice: among the
targets whose mean val ECE after the temperature is at most `MAX_ECE_AFTER_TEMPERATURE`, the one
with the lowest mean val brier-minFDE6; none qualifies -> no choice, said so.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence

from predictor.config import CLS_TARGETS
from predictor.study_runs import Evaluation, RecipeRun, mean_interval

#: The choice's calibration bar: mean val ECE of the top-mode probability after the temperature.
MAX_ECE_AFTER_TEMPERATURE = 0.05
#: The test-split figures the table reports per target (overall).
TABLE_METRICS = ("minFDE6", "brier_minFDE6", "MR6", "p_best6", "top1_is_best6")
CALIBRATION_METRICS = ("ECE", "brier", "endpoint_nll", "p_best6", "top1_accuracy")


def target_run_name(target: str, seed: int) -> str:
    return f"target-{target}-64-s{seed}"


def target_runs(seeds: Sequence[int], epochs: int) -> list[RecipeRun]:
    """The study's runs, each after `pioformer-64-s<k>` (whose stage 2 it starts from)."""
    runs = []
    for k in seeds:
        for target in CLS_TARGETS:
            runs.append(RecipeRun(
                target_run_name(target, k), ("--epochs", str(epochs), "--seed", str(k), "--cls-target", target), (3,),
                starts_from=(("--stage2-from", f"pioformer-64-s{k}", 2),), calibrate=True,
                evaluations=(Evaluation("val", split="val", calibrated=True), Evaluation("full", calibrated=True))))
    return runs


def _read(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


def summarise_targets(results: Path, seeds: Sequence[int]) -> dict[str, Any]:
    """Per target: the seeds evaluated, val ECE after the temperature and val brier-minFDE6 (the
    choice), the test split's metrics and calibration before / after, each a mean with its 95 %
    interval; and the chosen target."""
    table: dict[str, Any] = {}
    for target in CLS_TARGETS:
        rows = [(k, _read(results / target_run_name(target, k) / "eval-val.json"),
                 _read(results / target_run_name(target, k) / "eval-full.json")) for k in seeds]
        rows = [(k, v, t) for k, v, t in rows if v is not None and t is not None]
        if not rows:
            table[target] = {"seeds": []}
            continue
        table[target] = {
            "seeds": [k for k, _, _ in rows],
            "temperature": mean_interval([t["calibration"]["temperature"] for _, _, t in rows]),
            "val_ECE_after_temperature": mean_interval(
                [v["calibration"]["after_temperature"]["overall"]["ECE"] for _, v, _ in rows]),
            "val_brier_minFDE6": mean_interval([v["overall"]["brier_minFDE6"] for _, v, _ in rows]),
            "test": {m: mean_interval([t["overall"][m] for _, _, t in rows]) for m in TABLE_METRICS},
            "test_calibration": {when: {m: mean_interval([t["calibration"][when]["overall"][m] for _, _, t in rows])
                                        for m in CALIBRATION_METRICS}
                                 for when in ("before_temperature", "after_temperature")},
        }
    eligible = [t for t, row in table.items() if row["seeds"]
                and row["val_ECE_after_temperature"]["mean"] <= MAX_ECE_AFTER_TEMPERATURE]
    chosen = min(eligible, key=lambda t: table[t]["val_brier_minFDE6"]["mean"]) if eligible else None
    return {"rule": f"lowest mean val brier-minFDE6 among the targets whose mean val ECE after the temperature is "
                    f"<= {MAX_ECE_AFTER_TEMPERATURE}", "targets": table, "eligible": eligible, "chosen": chosen}


def _cell(interval: dict) -> str:
    ci = interval["ci95"]
    return f"{interval['mean']:.3f}" + ("" if ci is None else f" [{ci[0]:.3f}, {ci[1]:.3f}]")


def targets_markdown(summary: dict[str, Any]) -> str:
    """The target study's table (means over seeds, [95 % interval])."""
    lines = ["| target | seeds | T | val ECE after T | val brier-minFDE6 | test minFDE6 | test brier-minFDE6 "
             "| test p_best6 | test top-1 | test ECE before / after T |", "|---|---|---|---|---|---|---|---|---|---|"]
    for target, row in summary["targets"].items():
        if not row["seeds"]:
            lines.append(f"| {target} | not yet run | | | | | | | | |")
            continue
        test, cal = row["test"], row["test_calibration"]
        lines.append(f"| {target} | {','.join(map(str, row['seeds']))} | {_cell(row['temperature'])} | "
                     f"{_cell(row['val_ECE_after_temperature'])} | {_cell(row['val_brier_minFDE6'])} | "
                     f"{_cell(test['minFDE6'])} | {_cell(test['brier_minFDE6'])} | {_cell(test['p_best6'])} | "
                     f"{_cell(test['top1_is_best6'])} | {cal['before_temperature']['ECE']['mean']:.3f} / "
                     f"{cal['after_temperature']['ECE']['mean']:.3f} |")
    chosen = summary["chosen"]
    lines += ["", f"Rule: {summary['rule']}. Chosen: **{chosen or 'none qualifies'}**."]
    return "\n".join(lines) + "\n"
