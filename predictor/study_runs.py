"""The predictor study's vocabulary: a run (`RecipeRun`), an evaluation of it (`Evaluation`) and
a mean over seeds with its 95 % t interval (`mean_interval`), shared by the study
(predictor/recipe.py) and its parts (predictor/target_study.py, predictor/shipped_training.py)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

#: Two-sided 95 % Student t quantiles by degrees of freedom (mean over seeds).
T95 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}


@dataclass(frozen=True)
class Evaluation:
    name: str  #: eval-<name>.json
    predictor: str = "pioformer"  #: evaluate --predictor
    output_stage: int | None = None  #: evaluate --output-stage
    split: str = "test"  #: evaluate --split
    calibrated: bool = False  #: of RESULTS/<run>/calibrated.pt (the run's temperature fitted on val)


@dataclass(frozen=True)
class RecipeRun:
    name: str
    train_args: tuple[str, ...]  #: `pioformer train` options besides --data/--out/--stage/--resume
    stages: tuple[int, ...]  #: trained one call each, in order
    #: (train option, run, stage): a checkpoint of another run this one starts from.
    starts_from: tuple[tuple[str, str, int], ...] = ()
    evaluations: tuple[Evaluation, ...] = (Evaluation("full"),)
    #: Fit the temperature of the last stage's best.pt on the val split (RESULTS/<run>/calibrated.pt).
    calibrate: bool = False


def mean_interval(values: Sequence[float]) -> dict[str, Any]:
    """Mean over seeds with its two-sided 95 % t interval (None for a single seed)."""
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return {"mean": mean, "ci95": None, "values": list(values)}
    sd = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    half = T95.get(n - 1, 1.96) * sd / math.sqrt(n)
    return {"mean": mean, "ci95": [mean - half, mean + half], "values": list(values)}
