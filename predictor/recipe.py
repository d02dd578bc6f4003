"""`pioformer reproduce-predictor`: the predictor study (Pioformer vs the equal-budget CTN over
seeds, and the controls that isolate what each part adds), resumable across machines.

Every run trains one stage per `pioformer train` call. After each stage its best checkpoint,
`done.json` and `history.jsonl` are copied to RESULTS/<run>/stage<s>/ (a few MB), and every
evaluation JSON to RESULTS/<run>/eval-<name>.json. On a fresh machine, where RUNS/ and the
dataset are gone, the next invocation restores the finished stages from RESULTS/ and goes on
with the first unfinished one, so nothing finished is ever trained twice. A stage cut short
resumes from RUNS/<run>/stage<s>/last.pt while the machine keeps it.

The runs (batch 32, 200-step epochs: `--epoch-samples 6400`):
  pioformer-64-s<k>       three stages x 600 steps (the shipped recipe)
  ctn-64-s<k>             the CTN alone, 1,800 steps (the equal-budget baseline)
  no-prn-stage3-64-s<k>   "stage 3 without the PRN": from pioformer-64-s<k>'s stage 2, 600 more
                          steps of the stage-2 losses on stage 3's schedule
  no-prn-offsets-64-s<k>  "w/o PRN offsets": from pioformer-64-s<k>'s stage 2, 600 steps of stage 3's
                          own losses with the PRN's offsets held at zero (the losses the same, so the
                          difference is what the PRN itself adds)
  gnn-64-s<k>             messages among the hyperedge members for the HGNN, stages 2-3 on
                          pioformer-64-s<k>'s stage 1
  pairwise-gnn-64-s<k>    the plain pairwise graph (each agent attends to every neighbour within the
                          local radius, no affinity grouping) for the HGNN, stages 2-3 on
                          pioformer-64-s<k>'s stage 1
  ctn-position-64-s<k>    the CTN with HiVT's direct position output (no velocity residual)
Evaluations on the test split: every run's final output, plus Pioformer's main decoder alone
(`--output-stage 2`, its PRN offsets switched off), and constant velocity once.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from atomic_io import copy_atomic, write_text_atomic
from predictor.manifest import manifest_sha256
from predictor.study_runs import Evaluation, RecipeRun, mean_interval
from predictor.target_study import summarise_targets, target_runs, targets_markdown

#: The study's optimisation settings (README "Predictor"): 200 steps of batch 32 an epoch, a sample
#: the 50 m crop around one scored agent (the sampler its runs were measured with).
COMMON_TRAIN_ARGS = ("--epoch-samples", "6400", "--val-samples", "800", "--checkpoint-every", "50",
                     "--sampler", "crops", "--threads", "1", "--no-progress")
EPOCHS_PER_STAGE = 3  #: 600 steps
#: Every evaluation scores the agents of every 4th test window (`evaluate --sample-stride`): a
#: quarter of the forward passes, every scene and level still in (an evaluation of every agent ran
#: 21 CPU-minutes beside two trainings and had not finished).
EVAL_SAMPLE_STRIDE = 4
CTN_EPOCHS = 3 * EPOCHS_PER_STAGE  #: 1,800 steps, the three stages' budget
STAGE_FILES = ("best.pt", "done.json", "history.jsonl")
#: A calibrated run's checkpoint and its temperature fit, in RESULTS/<run>/.
CALIBRATED_FILE, TEMPERATURE_FILE = "calibrated.pt", "temperature.json"


def recipe(seeds: Sequence[int], control_seeds: Sequence[int]) -> list[RecipeRun]:
    """The runs, ordered so that every run comes after the runs it starts from."""
    runs: list[RecipeRun] = []
    for k in seeds:
        e = ("--epochs", str(EPOCHS_PER_STAGE), "--seed", str(k))
        runs.append(RecipeRun(f"pioformer-64-s{k}", e, (1, 2, 3),
                              evaluations=(Evaluation("full"), Evaluation("prn-off", output_stage=2))))
        runs.append(RecipeRun(f"ctn-64-s{k}", ("--variant", "ctn", "--epochs", str(CTN_EPOCHS), "--seed", str(k)),
                              (1,), evaluations=(Evaluation("full", predictor="ctn"),)))
    for k in control_seeds:
        e = ("--epochs", str(EPOCHS_PER_STAGE), "--seed", str(k))
        runs.append(RecipeRun(f"no-prn-stage3-64-s{k}", ("--variant", "no-prn", *e), (3,),
                              starts_from=(("--stage2-from", f"pioformer-64-s{k}", 2),)))
        runs.append(RecipeRun(f"gnn-64-s{k}", ("--variant", "gnn", *e), (2, 3),
                              starts_from=(("--stage1-from", f"pioformer-64-s{k}", 1),)))
        runs.append(RecipeRun(f"no-prn-offsets-64-s{k}", ("--variant", "no-prn-offsets", *e), (3,),
                              starts_from=(("--stage2-from", f"pioformer-64-s{k}", 2),)))
        runs.append(RecipeRun(f"pairwise-gnn-64-s{k}", ("--variant", "pairwise-gnn", *e), (2, 3),
                              starts_from=(("--stage1-from", f"pioformer-64-s{k}", 1),)))
    runs.append(RecipeRun(f"ctn-position-64-s{control_seeds[0]}",
                          ("--variant", "ctn", "--trajectory-param", "position", "--epochs", str(CTN_EPOCHS),
                           "--seed", str(control_seeds[0])), (1,), evaluations=(Evaluation("full", predictor="ctn"),)))
    return runs + target_runs(control_seeds, EPOCHS_PER_STAGE)


@dataclass
class Study:
    data: Path
    runs_dir: Path
    results: Path
    split: str = "test"
    eval_threads: int = 2
    log: Any = field(default=sys.stderr)

    def stage_done(self, run: str, stage: int) -> bool:
        return (self.results / run / f"stage{stage}" / "done.json").is_file()

    def restore(self, run: str, stage: int) -> None:
        """RESULTS/<run>/stage<s>/ -> RUNS/<run>/stage<s>/ where missing (a fresh machine)."""
        src, dst = self.results / run / f"stage{stage}", self.runs_dir / run / f"stage{stage}"
        dst.mkdir(parents=True, exist_ok=True)
        for name in STAGE_FILES:
            if (src / name).is_file() and not (dst / name).is_file():
                copy_atomic(src / name, dst / name)

    def keep(self, run: str, stage: int) -> None:
        """RUNS/<run>/stage<s>/ -> RESULTS/<run>/stage<s>/ (best.pt first, done.json last: a
        stage counts as kept only once its checkpoint is there)."""
        src, dst = self.runs_dir / run / f"stage{stage}", self.results / run / f"stage{stage}"
        dst.mkdir(parents=True, exist_ok=True)
        for name in STAGE_FILES:
            if (src / name).is_file():
                copy_atomic(src / name, dst / name)
        if (self.runs_dir / run / "run.json").is_file():
            copy_atomic(self.runs_dir / run / "run.json", self.results / run / "run.json")

    def train(self, spec: RecipeRun) -> None:
        from predictor import train as train_mod

        for other, stage in [(o, s) for _, o, s in spec.starts_from]:
            if not self.stage_done(other, stage):
                raise ValueError(f"{spec.name} starts from {other} stage {stage}, which has not finished; "
                                 f"train {other} first (the recipe orders them)")
        for stage in range(1, max(spec.stages) + 1):  # earlier finished stages back in place
            if self.stage_done(spec.name, stage):
                self.restore(spec.name, stage)
        for stage in spec.stages:
            if self.stage_done(spec.name, stage):
                continue
            starts = [a for flag, other, s in spec.starts_from
                      for a in (flag, str(self.results / other / f"stage{s}" / "best.pt"))]
            argv = ["--data", str(self.data), "--out", str(self.runs_dir / spec.name), "--stage", str(stage),
                    *spec.train_args, *starts, *COMMON_TRAIN_ARGS]
            if (self.runs_dir / spec.name / "run.json").is_file():
                argv.append("--resume")
            print(f"reproduce: {spec.name} stage {stage}: pioformer train {' '.join(argv)}", file=self.log)
            parser = argparse.ArgumentParser()
            train_mod.add_arguments(parser)
            train_mod.main(parser.parse_args(argv))
            self.keep(spec.name, stage)

    def evaluate(self, spec: RecipeRun) -> None:
        from predictor import evaluate as eval_mod

        checkpoint = self.results / spec.name / f"stage{spec.stages[-1]}" / "best.pt"
        if spec.calibrate:
            self.calibrate(spec.name, checkpoint)
        for ev in spec.evaluations:
            out = self.results / spec.name / f"eval-{ev.name}.json"
            if _evaluated(out, manifest_sha256(self.data)):
                continue
            scored = self.results / spec.name / CALIBRATED_FILE if ev.calibrated else checkpoint
            argv = ["--data", str(self.data), "--split", ev.split, "--predictor", ev.predictor,
                    "--checkpoint", str(scored), "--json", str(out), "--threads", str(self.eval_threads),
                    "--sample-stride", str(EVAL_SAMPLE_STRIDE)]
            if ev.output_stage is not None:
                argv += ["--output-stage", str(ev.output_stage)]
            self._run_evaluate(eval_mod, argv)

    def calibrate(self, run: str, checkpoint: Path, predictor: str = "pioformer") -> None:
        """RESULTS/<run>/calibrated.pt: `checkpoint` with its temperature fitted on the val split
        (fitted again when either file is missing or the fit was on another dataset). The
        calibrated copy is derived, so it is not committed: temperature.json records the fit."""
        from predictor import calibrate as cal_mod

        fit, calibrated = self.results / run / TEMPERATURE_FILE, self.results / run / CALIBRATED_FILE
        fitted_here = fit.is_file() and json.loads(fit.read_text()).get("data_manifest_sha256") == manifest_sha256(self.data)
        if fitted_here and calibrated.is_file():
            return
        argv = ["--data", str(self.data), "--split", "val", "--predictor", predictor, "--checkpoint", str(checkpoint),
                "--out", str(calibrated), "--json", str(fit), "--threads", str(self.eval_threads)]
        print(f"reproduce: pioformer calibrate {' '.join(argv)}", file=self.log)
        parser = argparse.ArgumentParser()
        cal_mod.add_arguments(parser)
        cal_mod.main(parser.parse_args(argv))

    def evaluate_cv(self) -> None:
        from predictor import evaluate as eval_mod

        out = self.results / "eval-cv.json"
        if not _evaluated(out, manifest_sha256(self.data)):
            self._run_evaluate(eval_mod, ["--data", str(self.data), "--split", self.split, "--predictor", "cv",
                                          "--json", str(out), "--sample-stride", str(EVAL_SAMPLE_STRIDE)])

    def _run_evaluate(self, eval_mod, argv: list[str]) -> None:
        print(f"reproduce: pioformer evaluate {' '.join(argv)}", file=self.log)
        parser = argparse.ArgumentParser()
        eval_mod.add_arguments(parser)
        eval_mod.main(parser.parse_args(argv))


def _evaluated(path: Path, data_sha256: str | None = None) -> bool:
    """An evaluation JSON of the recipe's samples is there (one of another stride, or with
    `data_sha256`, of another dataset, is redone)."""
    if not path.is_file():
        return False
    result = json.loads(path.read_text())
    return (result.get("sample_stride", 1) == EVAL_SAMPLE_STRIDE
            and (data_sha256 is None or result.get("data_manifest_sha256") == data_sha256))


def relative_change(ours: dict, base: dict, metric: str) -> float | None:
    a, b = ours.get(metric), base.get(metric)
    return None if a is None or b is None or b == 0 else 100.0 * (a / b - 1.0)


@dataclass(frozen=True)
class Comparison:
    """A variant's test metrics against a reference's, per seed and as a mean over seeds."""

    name: str
    claim: str  #: what the difference isolates
    variant: tuple[str, str]  #: (run name with {k} for the seed, evaluation name); run "" = the results folder
    reference: tuple[str, str]
    control: bool = False  #: over the control seeds (else the study's seeds)


#: change_pct = 100 (variant / reference - 1): negative where the variant's error is lower.
COMPARISONS = (
    Comparison("pioformer_vs_ctn", "Pioformer (3 stages x 600 steps) against the CTN alone trained as long "
               "(1,800 steps)", ("pioformer-64-s{k}", "full"), ("ctn-64-s{k}", "full")),
    Comparison("pioformer_vs_cv", "Pioformer against constant velocity", ("pioformer-64-s{k}", "full"), ("", "cv")),
    Comparison("prn_offsets_off", "the PRN's offsets switched off at inference (the stage-3 model's main decoder) "
               "against its full output", ("pioformer-64-s{k}", "prn-off"), ("pioformer-64-s{k}", "full")),
    Comparison("stage3_without_prn", "stage 3 without the PRN (600 more steps of the stage-2 losses on stage 3's "
               "schedule, from the same stage-2 checkpoint) against the full stage 3",
               ("no-prn-stage3-64-s{k}", "full"), ("pioformer-64-s{k}", "full"), control=True),
    Comparison("prn_offsets_zero", "w/o PRN offsets: stage 3's own losses with the PRN's offsets held at zero "
               "(from the same stage-2 checkpoint, same schedule) against the full stage 3",
               ("no-prn-offsets-64-s{k}", "full"), ("pioformer-64-s{k}", "full"), control=True),
    Comparison("pairwise_gnn", "pairwise messages among the hyperedge members in place of the HGNN (stages 2-3 from "
               "the same stage 1) against Pioformer", ("gnn-64-s{k}", "full"), ("pioformer-64-s{k}", "full"),
               control=True),
    Comparison("plain_pairwise_gnn", "the plain pairwise graph (every neighbour within the radius, no affinity "
               "grouping) in place of the HGNN (stages 2-3 from the same stage 1) against Pioformer",
               ("pairwise-gnn-64-s{k}", "full"), ("pioformer-64-s{k}", "full"), control=True),
    Comparison("position_output", "the CTN with HiVT's direct position output against the CTN with the "
               "constant-velocity prior plus a learned residual", ("ctn-position-64-s{k}", "full"),
               ("ctn-64-s{k}", "full"), control=True),
)
SUMMARY_METRICS = ("minADE6", "minFDE6", "MR6", "brier_minFDE6")
#: Issue targets on pioformer_vs_ctn's mean change [%] (README "Predictor"): (group, metric, at most).
CTN_TARGETS = (("overall", "minFDE6", -10.0), ("overall", "MR6", -15.0), ("overall", "brier_minFDE6", -6.0),
               ("strong", "minFDE6", -15.0))
CV_TARGET = ("overall", "minFDE6", -50.0)
#: HGNN against the plain pairwise graph (paper Table 6) in the strong level: Pioformer / GNN - 1 at most this [%].
HGNN_TARGET = ("strong", "minFDE6", -5.0)
#: The comparison HGNN_TARGET is judged on.
HGNN_COMPARISON = "plain_pairwise_gnn"


def _eval_path(results: Path, run: str, evaluation: str, seed: int) -> Path:
    return (results / run.format(k=seed) if run else results) / f"eval-{evaluation}.json"


def _group(result: dict, group: str) -> dict:
    return result["overall"] if group == "overall" else result["by_level"].get(group, {})


def compare(results: Path, comparison: Comparison, seeds: Sequence[int]) -> dict[str, Any]:
    """comparison's metrics per group (overall and per level): variant, reference and change [%],
    each a mean over the seeds whose two evaluations exist, with its 95 % t interval and per-seed values."""
    pairs = []
    for k in seeds:
        a, b = _eval_path(results, *comparison.variant, k), _eval_path(results, *comparison.reference, k)
        if _evaluated(a) and _evaluated(b):
            va, vb = json.loads(a.read_text()), json.loads(b.read_text())
            if va.get("data_manifest_sha256") == vb.get("data_manifest_sha256"):  # never two datasets
                pairs.append((k, va, vb))
    groups = ["overall"] + (list(pairs[0][1]["by_level"]) if pairs else [])
    table = {g: {m: {"variant": mean_interval([_group(v, g)[m] for _, v, _ in pairs]),
                     "reference": mean_interval([_group(r, g)[m] for _, _, r in pairs]),
                     "change_pct": mean_interval([x for x in (relative_change(_group(v, g), _group(r, g), m)
                                                              for _, v, r in pairs) if x is not None])}
                 for m in SUMMARY_METRICS}
             for g in groups} if pairs else {}
    return {"claim": comparison.claim, "variant": "/".join(comparison.variant),
            "reference": "/".join(comparison.reference), "seeds": [k for k, _, _ in pairs], "by_group": table}


def _target(comparison: dict, group: str, metric: str, at_most: float, change_of=lambda x: x) -> dict[str, Any]:
    """A target on a comparison's mean change: met (mean at most `at_most`, every seed's change of
    the same sign), and confirmed (the interval's far end meets it too)."""
    cell = comparison["by_group"].get(group, {}).get(metric)
    if not cell:
        return {"group": group, "metric": metric, "at_most_pct": at_most, "verdict": "not measured"}
    change = cell["change_pct"]
    mean = change_of(change["mean"])
    values = [change_of(v) for v in change["values"]]
    far = None if change["ci95"] is None else max(change_of(x) for x in change["ci95"])
    same_sign = all(v < 0 for v in values) or all(v > 0 for v in values)
    met = mean <= at_most and same_sign
    return {"group": group, "metric": metric, "at_most_pct": at_most, "mean_pct": mean, "per_seed_pct": values,
            "same_sign": same_sign, "interval_far_end_pct": far,
            "verdict": ("confirmed" if far is not None and far <= at_most else "met") if met else "missed"}


def summarise_study(results: Path, seeds: Sequence[int], control_seeds: Sequence[int] = (0,)) -> dict[str, Any]:
    """Every comparison of COMPARISONS from the eval JSONs, and the study's targets (CTN_TARGETS, CV_TARGET, HGNN_TARGET) on them."""
    out = {c.name: compare(results, c, control_seeds if c.control else seeds) for c in COMPARISONS}
    targets = [_target(out["pioformer_vs_ctn"], *t) for t in CTN_TARGETS]
    targets.append(_target(out["pioformer_vs_cv"], *CV_TARGET))
    # HGNN vs the plain pairwise graph (GNN / Pioformer - 1): Pioformer / GNN - 1 = 1 / (1 + c) - 1
    targets.append({**_target(out[HGNN_COMPARISON], *HGNN_TARGET,
                              change_of=lambda c: 100.0 * (1.0 / (1.0 + c / 100.0) - 1.0)),
                    "note": "HGNN (Pioformer) against the plain pairwise GNN"})
    worse = []
    main = out["pioformer_vs_ctn"]["by_group"]
    for level, cell in main.items():
        change = cell["minFDE6"]["change_pct"]
        if level != "overall" and change["ci95"] is not None and change["ci95"][0] > 0:
            worse.append(level)
    return {"seeds": list(seeds), "control_seeds": list(control_seeds), "eval_sample_stride": EVAL_SAMPLE_STRIDE,
            "comparisons": out, "targets": targets, "levels_where_pioformer_is_worse_beyond_the_seeds": worse}


def _fmt_change(cell: dict) -> str:
    ch = cell["change_pct"]
    seeds = ", ".join(f"{v:+.1f}" for v in ch["values"])
    ci = "" if ch["ci95"] is None else f" [{ch['ci95'][0]:+.1f}, {ch['ci95'][1]:+.1f}]"
    return f"{ch['mean']:+.1f} %{ci} ({seeds})"


def summary_markdown(summary: dict[str, Any]) -> str:
    """The README's predictor tables from summarise_study's output."""
    lines = ["| comparison | seeds | minFDE6 variant / reference | minFDE6 change | MR6 change | brier-minFDE6 change "
             "| strong-level minFDE6 change |", "|---|---|---|---|---|---|---|"]
    for name, comp in summary["comparisons"].items():
        if not comp["seeds"]:
            lines.append(f"| {name}: {comp['claim']} | not yet run | | | | | |")
            continue
        g = comp["by_group"]
        fde = g["overall"]["minFDE6"]
        strong = _fmt_change(g["strong"]["minFDE6"]) if "strong" in g else "-"
        lines.append(f"| {name}: {comp['claim']} | {','.join(map(str, comp['seeds']))} | "
                     f"{fde['variant']['mean']:.3f} / {fde['reference']['mean']:.3f} | {_fmt_change(fde)} | "
                     f"{_fmt_change(g['overall']['MR6'])} | {_fmt_change(g['overall']['brier_minFDE6'])} | {strong} |")
    main = summary["comparisons"]["pioformer_vs_ctn"]
    if main["seeds"]:
        lines += ["", f"Pioformer against the CTN by level, seeds {','.join(map(str, main['seeds']))} (means; "
                      "change: mean [95 % interval] (per seed)):", "",
                  "| level | minFDE6 Pioformer / CTN | minFDE6 change | MR6 Pioformer / CTN | MR6 change |",
                  "|---|---|---|---|---|"]
        for level, g in main["by_group"].items():
            fde, mr = g["minFDE6"], g["MR6"]
            lines.append(f"| {level} | {fde['variant']['mean']:.3f} / {fde['reference']['mean']:.3f} | "
                         f"{_fmt_change(fde)} | {mr['variant']['mean']:.3f} / {mr['reference']['mean']:.3f} | "
                         f"{_fmt_change(mr)} |")
    lines += ["", "| target | mean | per seed | interval's far end | verdict |", "|---|---|---|---|---|"]
    for t in summary["targets"]:
        label = f"{t.get('note', 'Pioformer vs ' + ('CV' if t['at_most_pct'] == CV_TARGET[2] else 'CTN'))}: " \
                f"{t['group']} {t['metric']} <= {t['at_most_pct']:+.0f} %"
        if t["verdict"] == "not measured":
            lines.append(f"| {label} | | | | not measured |")
            continue
        far = "-" if t["interval_far_end_pct"] is None else f"{t['interval_far_end_pct']:+.1f} %"
        lines.append(f"| {label} | {t['mean_pct']:+.1f} % | {', '.join(f'{v:+.1f}' for v in t['per_seed_pct'])} | "
                     f"{far} | **{t['verdict']}** |")
    worse = summary["levels_where_pioformer_is_worse_beyond_the_seeds"]
    if summary["comparisons"]["pioformer_vs_ctn"]["seeds"]:
        lines.append(f"| no level where Pioformer's minFDE6 is worse than the CTN's beyond the seeds' spread (the "
                     f"interval's near end above 0) | | | | **{'missed: ' + ', '.join(worse) if worse else 'met'}** |")
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default="data/default", help="dataset folder (default data/default)")
    parser.add_argument("--runs", default="runs/predictor", help="training folders (default runs/predictor)")
    parser.add_argument("--results", default="results/predictor",
                        help="where finished stages and evaluations are kept, to commit (default results/predictor)")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds of Pioformer and the CTN (default 0,1,2)")
    parser.add_argument("--control-seeds", default="0", help="seeds of the controls (default 0)")
    parser.add_argument("--only", default=None, help="comma list of run names to do now (default: all, in order)")
    parser.add_argument("--list", action="store_true", help="list the runs and what is finished, then stop")
    parser.add_argument("--summary", action="store_true",
                        help="only write summary.json and summary.md from the evaluations there, then stop")


def _seeds(text: str, flag: str) -> list[int]:
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"{flag} {text!r}: expected a comma list of integers >= 0, e.g. 0,1,2") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"{flag} {text!r}: expected a comma list of integers >= 0, e.g. 0,1,2")
    return seeds


def main(args: argparse.Namespace) -> int:
    seeds, control_seeds = _seeds(args.seeds, "--seeds"), _seeds(args.control_seeds, "--control-seeds")
    runs = recipe(seeds, control_seeds)
    study = Study(Path(args.data), Path(args.runs), Path(args.results))
    if args.list:
        for spec in runs:
            done = [s for s in spec.stages if study.stage_done(spec.name, s)]
            evals = [e.name for e in spec.evaluations if _evaluated(study.results / spec.name / f"eval-{e.name}.json")]
            print(f"{spec.name:<24} stages {list(spec.stages)} done {done}  evaluations done {evals}")
        return 0
    if args.summary:
        return _write_summary(study, seeds, control_seeds)
    chosen = runs if not args.only else [r for r in runs if r.name in set(args.only.split(","))]
    unknown = set(args.only.split(",")) - {r.name for r in runs} if args.only else set()
    if unknown:
        raise ValueError(f"--only names unknown runs {sorted(unknown)}; known: {', '.join(r.name for r in runs)}")
    study.results.mkdir(parents=True, exist_ok=True)
    study.evaluate_cv()
    for spec in chosen:
        study.train(spec)
        study.evaluate(spec)
    return _write_summary(study, seeds, control_seeds)


def _write_summary(study: Study, seeds: Sequence[int], control_seeds: Sequence[int]) -> int:
    summary = summarise_study(study.results, seeds, control_seeds)
    summary["classification_targets"] = summarise_targets(study.results, control_seeds)
    write_text_atomic(study.results / "summary.json", json.dumps(summary, indent=2) + "\n")
    write_text_atomic(study.results / "summary.md", summary_markdown(summary) + "\n"
                      + targets_markdown(summary["classification_targets"]))
    pairs = summary["comparisons"]["pioformer_vs_ctn"]["seeds"]
    print(f"reproduce: {len(pairs)} Pioformer/CTN seed pair(s) evaluated; {study.results / 'summary.md'}")
    return 0
