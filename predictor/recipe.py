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
                          steps of the stage-2 losses on stage 3's schedule (the PRN's own share)
  gnn-64-s<k>             the pairwise GNN for the HGNN, stages 2-3 on pioformer-64-s<k>'s stage 1
  ctn-position-64-s<k>    the CTN with HiVT's direct position output (no velocity residual)
Evaluations on the test split: every run's final output, plus Pioformer's main decoder alone
(`--output-stage 2`, its PRN offsets switched off), and constant velocity once.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from predictor.atomic_io import write_text_atomic

#: The shipped recipe's optimisation settings (README "Predictor"): 200 steps of batch 32 an epoch.
COMMON_TRAIN_ARGS = ("--epoch-samples", "6400", "--val-samples", "800", "--checkpoint-every", "50",
                     "--threads", "1", "--no-progress")
EPOCHS_PER_STAGE = 3  #: 600 steps
#: Every evaluation scores every 4th scoreable test sample (`evaluate --sample-stride`): a test
#: window holds about 12 focal agents of one scene, so all 2,600 test windows stay in, at a
#: quarter of the forward passes (one Pioformer evaluation of all 32,434 took ~15 CPU-minutes).
EVAL_SAMPLE_STRIDE = 4
CTN_EPOCHS = 3 * EPOCHS_PER_STAGE  #: 1,800 steps, the three stages' budget
STAGE_FILES = ("best.pt", "done.json", "history.jsonl")
#: Two-sided 95 % Student t quantiles by degrees of freedom (mean over seeds).
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


@dataclass(frozen=True)
class Evaluation:
    name: str  #: eval-<name>.json
    predictor: str = "pioformer"  #: evaluate --predictor
    output_stage: int | None = None  #: evaluate --output-stage


@dataclass(frozen=True)
class RecipeRun:
    name: str
    train_args: tuple[str, ...]  #: `pioformer train` options besides --data/--out/--stage/--resume
    stages: tuple[int, ...]  #: trained one call each, in order
    #: (train option, run, stage): a checkpoint of another run this one starts from.
    starts_from: tuple[tuple[str, str, int], ...] = ()
    evaluations: tuple[Evaluation, ...] = (Evaluation("full"),)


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
    runs.append(RecipeRun(f"ctn-position-64-s{control_seeds[0]}",
                          ("--variant", "ctn", "--trajectory-param", "position", "--epochs", str(CTN_EPOCHS),
                           "--seed", str(control_seeds[0])), (1,), evaluations=(Evaluation("full", predictor="ctn"),)))
    return runs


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
                shutil.copy2(src / name, dst / name)

    def keep(self, run: str, stage: int) -> None:
        """RUNS/<run>/stage<s>/ -> RESULTS/<run>/stage<s>/ (best.pt first, done.json last: a
        stage counts as kept only once its checkpoint is there)."""
        src, dst = self.runs_dir / run / f"stage{stage}", self.results / run / f"stage{stage}"
        dst.mkdir(parents=True, exist_ok=True)
        for name in STAGE_FILES:
            if (src / name).is_file():
                tmp = dst / (name + ".tmp")
                shutil.copy2(src / name, tmp)
                tmp.replace(dst / name)
        if (self.runs_dir / run / "run.json").is_file():
            shutil.copy2(self.runs_dir / run / "run.json", self.results / run / "run.json")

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
        for ev in spec.evaluations:
            out = self.results / spec.name / f"eval-{ev.name}.json"
            if _evaluated(out):
                continue
            argv = ["--data", str(self.data), "--split", self.split, "--predictor", ev.predictor,
                    "--checkpoint", str(checkpoint), "--json", str(out), "--threads", str(self.eval_threads),
                    "--sample-stride", str(EVAL_SAMPLE_STRIDE)]
            if ev.output_stage is not None:
                argv += ["--output-stage", str(ev.output_stage)]
            self._run_evaluate(eval_mod, argv)

    def evaluate_cv(self) -> None:
        from predictor import evaluate as eval_mod

        out = self.results / "eval-cv.json"
        if not _evaluated(out):
            self._run_evaluate(eval_mod, ["--data", str(self.data), "--split", self.split, "--predictor", "cv",
                                          "--json", str(out), "--sample-stride", str(EVAL_SAMPLE_STRIDE)])

    def _run_evaluate(self, eval_mod, argv: list[str]) -> None:
        print(f"reproduce: pioformer evaluate {' '.join(argv)}", file=self.log)
        parser = argparse.ArgumentParser()
        eval_mod.add_arguments(parser)
        eval_mod.main(parser.parse_args(argv))


def _evaluated(path: Path) -> bool:
    """An evaluation JSON of the recipe's samples is there (one of another stride is redone)."""
    if not path.is_file():
        return False
    return json.loads(path.read_text()).get("sample_stride", 1) == EVAL_SAMPLE_STRIDE


def mean_interval(values: Sequence[float]) -> dict[str, Any]:
    """Mean over seeds with its two-sided 95 % t interval (None for a single seed)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "values": list(values)}
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = T95.get(n - 1, 1.96) * sd / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "values": list(values)}


def relative_change(ours: dict, base: dict, metric: str) -> float | None:
    a, b = ours.get(metric), base.get(metric)
    return None if a is None or b is None or b == 0 else 100.0 * (a / b - 1.0)


def summarise_study(results: Path, seeds: Sequence[int]) -> dict[str, Any]:
    """Pioformer vs the CTN per seed and over seeds (overall and per level), from the eval JSONs."""
    metrics = ("minADE6", "minFDE6", "MR6", "brier_minFDE6")
    pairs = []
    for k in seeds:
        ours, base = results / f"pioformer-64-s{k}" / "eval-full.json", results / f"ctn-64-s{k}" / "eval-full.json"
        if _evaluated(ours) and _evaluated(base):
            pairs.append((k, json.loads(ours.read_text()), json.loads(base.read_text())))
    groups = ["overall"] + (list(pairs[0][1]["by_level"]) if pairs else [])
    table: dict[str, Any] = {}
    for g in groups:
        def pick(r):
            return r["overall"] if g == "overall" else r["by_level"].get(g, {})
        table[g] = {m: {"pioformer": mean_interval([pick(o)[m] for _, o, _ in pairs]),
                        "ctn": mean_interval([pick(c)[m] for _, _, c in pairs]),
                        "change_pct": mean_interval([x for x in (relative_change(pick(o), pick(c), m) for _, o, c in pairs)
                                                     if x is not None])}
                    for m in metrics} if pairs else {}
    return {"seeds": [k for k, _, _ in pairs], "by_group": table}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", default="data/default", help="dataset folder (default data/default)")
    parser.add_argument("--runs", default="runs/predictor", help="training folders (default runs/predictor)")
    parser.add_argument("--results", default="results/predictor",
                        help="where finished stages and evaluations are kept, to commit (default results/predictor)")
    parser.add_argument("--seeds", default="0,1,2", help="training seeds of Pioformer and the CTN (default 0,1,2)")
    parser.add_argument("--control-seeds", default="0", help="seeds of the controls (default 0)")
    parser.add_argument("--only", default=None, help="comma list of run names to do now (default: all, in order)")
    parser.add_argument("--list", action="store_true", help="list the runs and what is finished, then stop")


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
    chosen = runs if not args.only else [r for r in runs if r.name in set(args.only.split(","))]
    unknown = set(args.only.split(",")) - {r.name for r in runs} if args.only else set()
    if unknown:
        raise ValueError(f"--only names unknown runs {sorted(unknown)}; known: {', '.join(r.name for r in runs)}")
    study.results.mkdir(parents=True, exist_ok=True)
    study.evaluate_cv()
    for spec in chosen:
        study.train(spec)
        study.evaluate(spec)
    summary = summarise_study(study.results, seeds)
    write_text_atomic(study.results / "summary.json", json.dumps(summary, indent=2) + "\n")
    print(f"reproduce: {len(summary['seeds'])} seed pair(s) evaluated; {study.results / 'summary.json'}")
    return 0
