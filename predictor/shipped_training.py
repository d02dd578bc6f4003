"""`pioformer train-shipped`: the training of the weights the project ships, resumable on a fresh machine.

Pioformer seed 0 on scene windows, each stage at least `min_steps` and at most `max_steps` steps
of 32 windows, validated every `validate_every_steps` steps on `val_agents` scored agents and
stopped once brier-minFDE6 has not improved for `patience` validations (after `min_steps`); then
a CTN trained for as many steps as the three stages took together, so the two compare at one
budget. Each stage trains in chunks of `chunk_steps` (`pioformer train --pause-at-step`): after
every chunk the run's resume state and history are copied to RESULTS/<run>/stage<s>/progress/,
and finished stages as the predictor study keeps them (predictor/recipe.py), so the next
invocation on a fresh machine restores them and continues where the last chunk ended, exactly.
Then each model's temperature is fitted on the val split (`pioformer calibrate`) and the
calibrated checkpoints, and the weights shipped before them, are evaluated on the test split,
every agent once (`pioformer evaluate`). Nothing here decides to ship: the README's predictor
table and predictor/weights/ are rebuilt from RESULTS by hand, after reading the evaluations.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

from atomic_io import copy_atomic
from cli_values import int_at_least, positive_float
from predictor.config import CLS_TARGETS, DEFAULT_CLS_TEMPERATURE
from predictor.recipe import CALIBRATED_FILE, Study
from predictor.study_runs import RecipeRun

#: What a chunk leaves in a stage folder that a resume on another machine needs: the resume state
#: (copied whole, atomically, so previous.pt, its local fallback, is not kept: it would double what
#: every committed chunk adds) and the history.
PROGRESS_FILES = ("last.pt", "history.jsonl")


@dataclass(frozen=True)
class ShippedRecipe:
    min_steps: int = 2000
    max_steps: int = 6000
    patience: int = 3  #: validations without a better brier-minFDE6
    validate_every_steps: int = 200
    batch_size: int = 32
    val_agents: int = 800
    chunk_steps: int = 400
    seed: int = 0
    #: The target study's pick (results/predictor, "Classification targets"): none met its ECE
    #: bar, mixture-nll came nearest at wta's accuracy.
    cls_target: str = "mixture-nll"
    cls_temperature: float = DEFAULT_CLS_TEMPERATURE

    def common_args(self) -> tuple[str, ...]:
        """`pioformer train` options of every stage: windows, the selection metric, validation cadence."""
        return ("--sampler", "windows", "--select-metric", "brier_minFDE6", "--batch-size", str(self.batch_size),
                "--epoch-samples", str(self.validate_every_steps * self.batch_size),
                "--val-samples", str(self.val_agents), "--seed", str(self.seed),
                "--checkpoint-every", "50", "--threads", "1", "--no-progress")

    def pioformer(self) -> RecipeRun:
        epochs = math.ceil(self.max_steps / self.validate_every_steps)
        return RecipeRun(f"pioformer-ship-s{self.seed}", (
            "--epochs", str(epochs), "--max-steps", str(self.max_steps), "--min-steps", str(self.min_steps),
            "--patience", str(self.patience), "--cls-target", self.cls_target,
            "--cls-temperature", str(self.cls_temperature), *self.common_args()), (1, 2, 3))

    def ctn(self, steps: int) -> RecipeRun:
        """The CTN alone for `steps` steps (the Pioformer's three stages' total), no early stop."""
        return RecipeRun(f"ctn-ship-s{self.seed}", (
            "--variant", "ctn", "--epochs", str(math.ceil(steps / self.validate_every_steps)),
            "--max-steps", str(steps), "--cls-target", self.cls_target,
            "--cls-temperature", str(self.cls_temperature), *self.common_args()), (1,))


@dataclass
class ChunkedStudy(Study):
    """A Study whose stages train in chunks of `chunk_steps`, each chunk's progress kept in RESULTS."""

    chunk_steps: int = ShippedRecipe.chunk_steps

    def progress_dir(self, run: str, stage: int) -> Path:
        return self.results / run / f"stage{stage}" / "progress"

    def restore(self, run: str, stage: int) -> None:
        super().restore(run, stage)
        src, dst = self.progress_dir(run, stage), self.runs_dir / run / f"stage{stage}"
        for name in PROGRESS_FILES:
            if (src / name).is_file() and not (dst / name).is_file():
                dst.mkdir(parents=True, exist_ok=True)
                copy_atomic(src / name, dst / name)
        if (self.results / run / "run.json").is_file() and not (self.runs_dir / run / "run.json").is_file():
            copy_atomic(self.results / run / "run.json", self.runs_dir / run / "run.json")

    def keep_progress(self, run: str, stage: int) -> None:
        src, dst = self.runs_dir / run / f"stage{stage}", self.progress_dir(run, stage)
        dst.mkdir(parents=True, exist_ok=True)
        for name in PROGRESS_FILES:
            if (src / name).is_file():
                copy_atomic(src / name, dst / name)
        copy_atomic(self.runs_dir / run / "run.json", self.results / run / "run.json")

    def train_stage_in_chunks(self, spec: RecipeRun, stage: int) -> None:
        from predictor import train as train_mod
        from predictor.checkpoint import read_checkpoint

        self.restore(spec.name, stage)
        sdir = self.runs_dir / spec.name / f"stage{stage}"
        while not self.stage_done(spec.name, stage):
            step = int(read_checkpoint(sdir / "last.pt")["step"]) if (sdir / "last.pt").is_file() else 0
            argv = ["--data", str(self.data), "--out", str(self.runs_dir / spec.name), "--stage", str(stage),
                    *spec.train_args, "--pause-at-step", str(step + self.chunk_steps)]
            if (self.runs_dir / spec.name / "run.json").is_file():
                argv.append("--resume")
            print(f"train-shipped: {spec.name} stage {stage} from step {step}: pioformer train {' '.join(argv)}",
                  file=self.log)
            parser = argparse.ArgumentParser()
            train_mod.add_arguments(parser)
            train_mod.main(parser.parse_args(argv))
            if (sdir / "done.json").is_file():
                self.keep(spec.name, stage)
            else:
                self.keep_progress(spec.name, stage)

    def calibrate_and_evaluate(self, spec: RecipeRun, predictor: str) -> None:
        """val-split temperature into RESULTS/<run>/calibrated.pt (Study.calibrate), then its
        test-split evaluation."""
        self.calibrate(spec.name, self.results / spec.name / f"stage{spec.stages[-1]}" / "best.pt", predictor)
        self.evaluate_once(predictor, self.results / spec.name / CALIBRATED_FILE,
                           self.results / spec.name / "eval-test.json")

    def evaluate_once(self, predictor: str, checkpoint: Path | None, out: Path) -> None:
        from predictor import evaluate as eval_mod
        from predictor.manifest import manifest_sha256

        if out.is_file() and json.loads(out.read_text()).get("data_manifest_sha256") == manifest_sha256(self.data):
            return
        argv = ["--data", str(self.data), "--split", self.split, "--predictor", predictor, "--json", str(out),
                "--threads", str(self.eval_threads)]
        self._run(eval_mod, argv + (["--checkpoint", str(checkpoint)] if checkpoint is not None else []))

    def _run(self, module, argv: list[str]) -> None:
        print(f"train-shipped: {module.__name__} {' '.join(argv)}", file=self.log)
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        module.main(parser.parse_args(argv))


def total_steps(results: Path, spec: RecipeRun) -> int:
    """The steps a finished run's stages took together (their done.json)."""
    return sum(int(json.loads((results / spec.name / f"stage{s}" / "done.json").read_text())["steps"])
               for s in spec.stages)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    r = ShippedRecipe()
    parser.add_argument("--data", default="data/default", help="dataset folder (default data/default)")
    parser.add_argument("--runs", default="runs/shipped", help="training folders (default runs/shipped)")
    parser.add_argument("--results", default="results/predictor/shipped",
                        help="progress, finished stages, temperatures and evaluations, to commit "
                             "(default results/predictor/shipped)")
    parser.add_argument("--cls-target", default=r.cls_target, choices=CLS_TARGETS,
                        help="the classification target the target study chose (default %(default)s)")
    parser.add_argument("--cls-temperature", type=positive_float, default=r.cls_temperature, metavar="METRES",
                        help="the soft target's temperature (default %(default)s)")
    parser.add_argument("--seed", type=int_at_least(0), default=r.seed, help="training seed (default 0)")
    parser.add_argument("--only", choices=("pioformer", "ctn", "evaluate"), default=None,
                        help="do only this part now (default: all, in order)")


def main(args: argparse.Namespace) -> int:
    recipe = ShippedRecipe(seed=args.seed, cls_target=args.cls_target, cls_temperature=args.cls_temperature)
    study = ChunkedStudy(Path(args.data), Path(args.runs), Path(args.results), chunk_steps=recipe.chunk_steps)
    study.results.mkdir(parents=True, exist_ok=True)
    pioformer = recipe.pioformer()
    if args.only in (None, "pioformer"):
        for stage in pioformer.stages:
            study.train_stage_in_chunks(pioformer, stage)
    if args.only in (None, "ctn", "evaluate"):
        if not all(study.stage_done(pioformer.name, s) for s in pioformer.stages):
            raise ValueError(f"the CTN trains as many steps as {pioformer.name}'s three stages took; "
                             "finish them first (train-shipped --only pioformer)")
        ctn = recipe.ctn(total_steps(study.results, pioformer))
        if args.only != "evaluate":
            study.train_stage_in_chunks(ctn, 1)
    if args.only in (None, "evaluate"):
        study.calibrate_and_evaluate(pioformer, "pioformer")
        study.calibrate_and_evaluate(ctn, "ctn")
        for name in ("pioformer", "ctn"):  # the weights shipped now (no --checkpoint), on the same split
            study.evaluate_once(name, None, study.results / f"eval-test-shipped-before-{name}.json")
    print(f"train-shipped: done; {study.results}", file=sys.stderr)
    return 0
