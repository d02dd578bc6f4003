"""`pioformer evaluate`: open-loop Argoverse metrics of a predictor on a dataset split.

Metrics are computed for the focal agent of each sample whose 30 future steps are all
observed, overall, per interaction level and per scene. The mode probabilities are those
predict() gives: softmax(logits / T), T the checkpoint's temperature (`pioformer calibrate`,
1.0 if never fitted). Beside them, "calibration" holds the calibration metrics
(predictor/calibration.py) overall and per level, before (T = 1) and after the temperature,
and --json writes a reliability diagram beside the JSON (<stem>-reliability.png).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any, Mapping, Sequence

import numpy as np

from atomic_io import write_text_atomic
from cli_values import int_at_least
from predictor.calibration import (ENDPOINT_DENSITY, best_mode_by_fde, grouped_calibration, log_softmax, softmax,
                                   write_reliability_diagram)
from predictor.data import LEVEL_NAMES, focal_complete, load_split
from predictor.errors import PredictorInputError
from predictor.metrics import grouped_metrics, per_agent_metrics, summarise
from predictor.sample import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES, history_only

PREDICTORS = ("pioformer", "ctn", "cv")
METRIC_KEYS = ("minADE6", "minFDE6", "MR6", "brier_minFDE6", "p_best6", "top1_is_best6")


def model_focal_logits(model, samples: Sequence[Mapping[str, Any]], stage: int | None = None, batch_size: int = 32,
                       device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Focal-agent predictions of a Pioformer on samples (local frame, matching the targets).

    -> traj [S, K, F, 2], logits [S, K], endpoint Laplace scales [S, K, 2] (the last future
    step), gt [S, F, 2]. Runs in eval mode without the auxiliary decoder unless the stage needs it.
    """
    import torch

    from predictor.data import collate, scene_tensors

    was_training = model.training
    model.eval()
    trajs, logits_out, scales, gts = [], [], [], []
    radius = model.cfg.local_radius
    with torch.inference_mode():
        for start in range(0, len(samples), batch_size):
            batch = collate([scene_tensors(s, radius, validate=False) for s in samples[start:start + batch_size]]).to(device)
            loc, logits, scale = model(batch, stage=stage, need_aux=False).final()
            trajs.append(loc[:, batch.focal].transpose(0, 1).float().cpu().numpy())
            logits_out.append(logits[batch.focal].double().cpu().numpy())
            scales.append(scale[:, batch.focal, -1].transpose(0, 1).double().cpu().numpy())
            gts.append(batch.y[batch.focal].float().cpu().numpy())
    model.train(was_training)
    return np.concatenate(trajs), np.concatenate(logits_out), np.concatenate(scales), np.concatenate(gts)


def model_focal_outputs(model, samples: Sequence[Mapping[str, Any]], stage: int | None = None, batch_size: int = 32,
                        device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`model_focal_logits` as traj [S, K, F, 2], probs softmax(logits) [S, K] (no temperature), gt [S, F, 2]."""
    traj, logits, _, gt = model_focal_logits(model, samples, stage, batch_size, device)
    return traj, softmax(logits), gt


def cv_focal_outputs(samples: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant-velocity predictions of the focal agents, world frame: traj, probs, gt."""
    from predictor.baselines import ConstantVelocityPredictor

    cv = ConstantVelocityPredictor()
    trajs, probs, gts = [], [], []
    for s in samples:
        f = int(s["focal"])
        pred = cv.predict(history_only(s))
        trajs.append(pred.traj[f])
        probs.append(pred.probs[f])
        gts.append(np.asarray(s["agent_pos"], np.float64)[f, HISTORY_STEPS:])
    return np.stack(trajs), np.stack(probs), np.stack(gts)


def metric_table(samples: Sequence[Mapping[str, Any]], traj: np.ndarray, probs: np.ndarray, gt: np.ndarray) -> dict[str, Any]:
    per_agent = per_agent_metrics(traj, probs, gt, np.ones(gt.shape[:2], bool))
    levels = np.array([int(s.get("level", -1)) for s in samples])
    out = grouped_metrics(per_agent, levels, NUM_MODES, LEVEL_NAMES)
    scenes = np.array([str(s.get("scene", "")) for s in samples])
    out["by_scene"] = {name: summarise({k: v[scenes == name] for k, v in per_agent.items()}, NUM_MODES)
                       for name in sorted(set(scenes))}
    return out


def scorable_samples(samples: Sequence[Mapping[str, Any]], sample_stride: int = 1, what: str = "score"
                     ) -> list[Mapping[str, Any]]:
    """Every `sample_stride`-th sample whose focal agent has all its future steps observed, in order;
    PredictorInputError when the split has none."""
    keep = focal_complete(samples)
    if not keep:
        raise PredictorInputError(f"no sample of this split ({len(samples)} samples) has a focal agent with all "
                                  f"{FUTURE_STEPS} future steps observed; expected at least one to {what} "
                                  "(choose another --split, or regenerate the dataset)")
    return [samples[i] for i in keep[::sample_stride]]


def load_for_evaluation(predictor: str, checkpoint: str | None, output_stage: int | None) -> tuple[Any, dict[str, Any]]:
    """(model, info) of a Pioformer / CTN, `output_stage` checked against the checkpoint's stage."""
    from predictor.inference import load_predictor_model

    model, meta = load_predictor_model(predictor, checkpoint)
    if output_stage is not None:
        if not 1 <= output_stage <= meta["stage"]:
            raise PredictorInputError(f"--output-stage {output_stage}: the checkpoint's model is stage "
                                      f"{meta['stage']}; expected 1..{meta['stage']}")
        if output_stage != meta["stage"]:  # the temperature was fitted on the last stage's output
            meta = {**meta, "temperature": 1.0}
        meta = {**meta, "stage": output_stage, "output_stage": output_stage}
    return model, meta


def calibration_report(samples: Sequence[Mapping[str, Any]], traj: np.ndarray, logits: np.ndarray,
                       end_scale: np.ndarray | None, gt: np.ndarray, temperature: float) -> dict[str, Any]:
    """predictor/calibration.py's metrics overall and per level, before (T = 1) and after `temperature`.
    traj [S, K, F, 2], logits [S, K], end_scale [S, K, 2] or None (no scales: no endpoint NLL), gt [S, F, 2]."""
    best = best_mode_by_fde(traj, gt)
    levels = np.array([int(s.get("level", -1)) for s in samples])
    endpoint = None if end_scale is None else (traj[:, :, -1], end_scale, gt[:, -1])
    return {"temperature": temperature, "event": "the top mode is the best one by FDE",
            "endpoint_density": ENDPOINT_DENSITY if end_scale is not None else None,
            "before_temperature": grouped_calibration(log_softmax(logits), best, levels, LEVEL_NAMES, endpoint),
            "after_temperature": grouped_calibration(log_softmax(logits, temperature), best, levels, LEVEL_NAMES,
                                                     endpoint)}


def evaluate_samples(samples: Sequence[Mapping[str, Any]], predictor: str, checkpoint: str | None = None,
                     batch_size: int = 32, output_stage: int | None = None, sample_stride: int = 1) -> dict[str, Any]:
    """Metrics of the predictor's focal-agent predictions (probabilities with the checkpoint's
    temperature, as predict() gives them) and their calibration before and after it; `output_stage`
    scores an earlier stage's output of a later-stage model (2 on a stage-3 Pioformer: the main
    decoder, PRN offsets off). `sample_stride` N scores every N-th scoreable sample in the split's
    order (the same ones for every predictor)."""
    chosen = scorable_samples(samples, sample_stride)
    info: dict[str, Any] = {"predictor": predictor, "sample_stride": sample_stride}
    if predictor == "cv":
        traj, probs, gt = cv_focal_outputs(chosen)
        with np.errstate(divide="ignore"):
            logits, end_scale, temperature = np.log(probs), None, 1.0
    else:
        model, meta = load_for_evaluation(predictor, checkpoint, output_stage)
        info.update(meta)
        traj, logits, end_scale, gt = model_focal_logits(model, chosen, stage=meta["stage"], batch_size=batch_size)
        temperature = meta["temperature"]
    info.update(metric_table(chosen, traj, softmax(logits, temperature), gt))
    info["calibration"] = calibration_report(chosen, traj, logits, end_scale, gt, temperature)
    return info


def format_table(result: Mapping[str, Any]) -> str:
    header = f"{'group':<22}{'count':>7}" + "".join(f"{k:>15}" for k in METRIC_KEYS)
    lines = [header, "-" * len(header)]

    def row(name: str, m: Mapping[str, float]) -> str:
        return f"{name:<22}{m['count']:>7}" + "".join(
            f"{m[k]:>15.4f}" if m[k] is not None else f"{'-':>15}" for k in METRIC_KEYS)

    lines.append(row("overall", result["overall"]))
    for name, m in result["by_level"].items():
        lines.append(row(f"level {name}", m))
    for name, m in result.get("by_scene", {}).items():
        lines.append(row(f"scene {name}", m))
    if "calibration" in result:
        lines += ["", calibration_table(result["calibration"])]
    return "\n".join(lines)


def calibration_table(calibration: Mapping[str, Any]) -> str:
    """The calibration metrics overall and per level, before and after the temperature, as text."""
    keys = ("ECE", "brier", "endpoint_nll", "p_best6", "top1_accuracy", "mean_max_p", "entropy")
    header = f"{'calibration':<30}{'count':>7}" + "".join(f"{k:>14}" for k in keys)
    lines = [header, "-" * len(header)]
    for when, label in (("before_temperature", "T = 1"), ("after_temperature", f"T = {calibration['temperature']:.4g}")):
        groups = {"overall": calibration[when]["overall"], **{f"level {k}": v for k, v in calibration[when]["by_level"].items()}}
        for name, m in groups.items():
            lines.append(f"{name + ', ' + label:<30}{m['count']:>7}" + "".join(
                f"{m[k]:>14.4f}" if m[k] is not None else f"{'-':>14}" for k in keys))
    return "\n".join(lines)


def reliability_path(json_path: str | os.PathLike) -> str:
    """Where the reliability diagram of an evaluation JSON goes: <stem>-reliability.png beside it."""
    root, _ = os.path.splitext(str(json_path))
    return root + "-reliability.png"


def write_reliability(json_path: str | os.PathLike, result: Mapping[str, Any]) -> str:
    """The reliability diagram of `result` (all scored agents, before and after the temperature) as a PNG."""
    cal = result["calibration"]
    before, after = cal["before_temperature"]["overall"], cal["after_temperature"]["overall"]
    curves = {f"T = 1 (ECE {before['ECE']:.3f})": before["reliability"]}
    if cal["temperature"] != 1.0:
        curves[f"T = {cal['temperature']:.3g} (ECE {after['ECE']:.3f})"] = after["reliability"]
    path = reliability_path(json_path)
    write_reliability_diagram(path, curves, f"{result['predictor']} on {result.get('split', '')}: "
                                            f"{before['count']} agents")
    return path


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (manifest.json + shards)")
    parser.add_argument("--split", default="test", help="split to evaluate (default test)")
    parser.add_argument("--predictor", choices=PREDICTORS, default="pioformer")
    parser.add_argument("--checkpoint", default=None,
                        help="checkpoint .pt (default: the shipped weights of --predictor)")
    parser.add_argument("--json", default=None, help="write the result JSON here")
    parser.add_argument("--batch-size", type=int_at_least(1), default=32)
    parser.add_argument("--output-stage", type=int, default=None, choices=(1, 2, 3),
                        help="score this stage's output of the model (default: its last stage; 2 on a stage-3 "
                             "Pioformer = the main decoder's proposals, PRN offsets switched off)")
    parser.add_argument("--threads", type=int_at_least(1), default=2, help="torch CPU threads (default 2)")
    parser.add_argument("--sample-stride", type=int_at_least(1), default=1, metavar="N",
                        help="score every N-th scoreable sample of the split, in order (default 1: all). A split "
                             "holds about 12 focal agents per scene window, so a stride keeps every scene")


def main(args: argparse.Namespace) -> int:
    if args.predictor == "cv" and args.checkpoint:
        raise PredictorInputError("--checkpoint does not apply to --predictor cv; drop it or choose pioformer / ctn")
    if args.predictor != "cv":
        import torch

        torch.set_num_threads(max(1, args.threads))
    t0 = time.perf_counter()
    samples = load_split(args.data, args.split)
    if args.output_stage is not None and args.predictor == "cv":
        raise PredictorInputError("--output-stage does not apply to --predictor cv; drop it")
    result = evaluate_samples(samples, args.predictor, args.checkpoint, args.batch_size, args.output_stage,
                              args.sample_stride)
    result.update({"data": str(args.data), "split": args.split, "samples_in_split": len(samples),
                   "seconds": round(time.perf_counter() - t0, 2)})
    for group in [result["overall"], *result["by_level"].values(), *result["by_scene"].values()]:
        if group["count"] and any(v is None or not np.isfinite(v) for k, v in group.items() if k != "count"):
            raise ValueError(f"non-finite metric in {group}; the predictions contain NaN")
    print(f"{args.predictor} on {args.data} [{args.split}]: {result['overall']['count']} focal agents")
    print(format_table(result))
    if args.json:
        write_json_atomic(args.json, result)
        print(f"wrote {args.json} and {write_reliability(args.json, result)}", file=sys.stderr)
    return 0
