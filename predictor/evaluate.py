"""`pioformer evaluate`: open-loop Argoverse metrics of a predictor on a dataset split.

Metrics are computed for every scored agent of each sample (a labelled agent whose 30 future
steps are all observed, predictor/scored_agents.py), each once, overall, per interaction level
(the agent's own label) and per scene. The mode probabilities are those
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
from predictor.data import LEVEL_NAMES, load_split
from predictor.errors import PredictorInputError
from predictor.manifest import manifest_sha256
from predictor.metrics import grouped_metrics, per_agent_metrics, summarise
from predictor.sample import FUTURE_STEPS, HISTORY_STEPS, NUM_MODES, history_only
from predictor.scored_agents import ScoredAgents, scored_agents

PREDICTORS = ("pioformer", "ctn", "cv")
METRIC_KEYS = ("minADE6", "minFDE6", "MR6", "brier_minFDE6", "p_best6", "top1_is_best6")


def model_agent_logits(model, agents: ScoredAgents, stage: int | None = None, batch_size: int = 32,
                       device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A Pioformer's predictions of the scored agents (local frame, matching the targets); each
    sample runs whole (every agent of a window in one pass), `batch_size` samples a batch.

    -> traj [A, K, F, 2], logits [A, K], endpoint Laplace scales [A, K, 2] (the last future
    step), gt [A, F, 2]. Runs in eval mode without the auxiliary decoder unless the stage needs it.
    """
    import torch

    from predictor.data import collate, scene_tensors

    was_training = model.training
    model.eval()
    trajs, logits_out, scales, gts = [], [], [], []
    radius = model.cfg.local_radius
    groups = list(agents.by_sample())
    with torch.inference_mode():
        for start in range(0, len(groups), batch_size):
            chunk = groups[start:start + batch_size]
            scenes = [scene_tensors(agents.samples[i], radius, validate=False) for i, _ in chunk]
            batch = collate(scenes).to(device)
            offsets = np.cumsum([0] + [s["positions"].shape[0] for s in scenes[:-1]])
            rows = torch.from_numpy(np.concatenate([off + r for off, (_, r) in zip(offsets, chunk)])).to(device)
            loc, logits, scale = model(batch, stage=stage, need_aux=False).final()
            trajs.append(loc[:, rows].transpose(0, 1).float().cpu().numpy())
            logits_out.append(logits[rows].double().cpu().numpy())
            scales.append(scale[:, rows, -1].transpose(0, 1).double().cpu().numpy())
            gts.append(batch.y[rows].float().cpu().numpy())
    model.train(was_training)
    if not trajs:
        raise PredictorInputError("no scored agent to predict (an empty agent list)")
    return np.concatenate(trajs), np.concatenate(logits_out), np.concatenate(scales), np.concatenate(gts)


def model_agent_outputs(model, agents: ScoredAgents, stage: int | None = None, batch_size: int = 32,
                        device: str = "cpu") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`model_agent_logits` as traj [A, K, F, 2], probs softmax(logits) [A, K] (no temperature), gt [A, F, 2]."""
    traj, logits, _, gt = model_agent_logits(model, agents, stage, batch_size, device)
    return traj, softmax(logits), gt


def cv_agent_outputs(agents: ScoredAgents) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant-velocity predictions of the scored agents, world frame: traj, probs, gt."""
    from predictor.baselines import ConstantVelocityPredictor

    cv = ConstantVelocityPredictor()
    trajs, probs, gts = [], [], []
    for i, rows in agents.by_sample():
        sample = agents.samples[i]
        pred = cv.predict(history_only(sample))
        trajs.append(pred.traj[rows])
        probs.append(pred.probs[rows])
        gts.append(np.asarray(sample["agent_pos"], np.float64)[rows, HISTORY_STEPS:])
    return np.concatenate(trajs), np.concatenate(probs), np.concatenate(gts)


def metric_table(agents: ScoredAgents, traj: np.ndarray, probs: np.ndarray, gt: np.ndarray) -> dict[str, Any]:
    per_agent = per_agent_metrics(traj, probs, gt, np.ones(gt.shape[:2], bool))
    out = grouped_metrics(per_agent, agents.levels(), NUM_MODES, LEVEL_NAMES)
    scenes = agents.scenes()
    out["by_scene"] = {name: summarise({k: v[scenes == name] for k, v in per_agent.items()}, NUM_MODES)
                       for name in sorted(set(scenes))}
    return out


def scorable_agents(samples: Sequence[Mapping[str, Any]], sample_stride: int = 1, what: str = "score"
                    ) -> ScoredAgents:
    """Every scored agent of every `sample_stride`-th sample that has any, in order (a window is
    run whole, so a stride over windows, not over agents, is what saves time); PredictorInputError
    when the split has none."""
    agents = scored_agents(samples)
    if not len(agents):
        raise PredictorInputError(f"no sample of this split ({len(samples)} samples) has a labelled agent with all "
                                  f"{FUTURE_STEPS} future steps observed; expected at least one to {what} "
                                  "(choose another --split, or regenerate the dataset)")
    with_any = np.unique(agents.refs[:, 0])
    return agents.subset(np.isin(agents.refs[:, 0], with_any[::sample_stride]))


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


def calibration_report(levels: np.ndarray, traj: np.ndarray, logits: np.ndarray,
                       end_scale: np.ndarray | None, gt: np.ndarray, temperature: float) -> dict[str, Any]:
    """predictor/calibration.py's metrics overall and per level, before (T = 1) and after `temperature`.
    levels [A] (each agent's label), traj [A, K, F, 2], logits [A, K], end_scale [A, K, 2] or None (no
    scales: no endpoint NLL), gt [A, F, 2]."""
    best = best_mode_by_fde(traj, gt)
    endpoint = None if end_scale is None else (traj[:, :, -1], end_scale, gt[:, -1])
    return {"temperature": temperature, "event": "the top mode is the best one by FDE",
            "endpoint_density": ENDPOINT_DENSITY if end_scale is not None else None,
            "before_temperature": grouped_calibration(log_softmax(logits), best, levels, LEVEL_NAMES, endpoint),
            "after_temperature": grouped_calibration(log_softmax(logits, temperature), best, levels, LEVEL_NAMES,
                                                     endpoint)}


def evaluate_samples(samples: Sequence[Mapping[str, Any]], predictor: str, checkpoint: str | None = None,
                     batch_size: int = 32, output_stage: int | None = None, sample_stride: int = 1) -> dict[str, Any]:
    """Metrics of the predictor's predictions of every scored agent (probabilities with the
    checkpoint's temperature, as predict() gives them) and their calibration before and after it;
    `output_stage` scores an earlier stage's output of a later-stage model (2 on a stage-3
    Pioformer: the main decoder, PRN offsets off). `sample_stride` N scores the agents of every
    N-th sample with a scored agent, in the split's order (the same ones for every predictor)."""
    chosen = scorable_agents(samples, sample_stride)
    info: dict[str, Any] = {"predictor": predictor, "sample_stride": sample_stride}
    if predictor == "cv":
        traj, probs, gt = cv_agent_outputs(chosen)
        with np.errstate(divide="ignore"):
            logits, end_scale, temperature = np.log(probs), None, 1.0
    else:
        model, meta = load_for_evaluation(predictor, checkpoint, output_stage)
        info.update(meta)
        traj, logits, end_scale, gt = model_agent_logits(model, chosen, stage=meta["stage"], batch_size=batch_size)
        temperature = meta["temperature"]
    info.update(metric_table(chosen, traj, softmax(logits, temperature), gt))
    info["calibration"] = calibration_report(chosen.levels(), traj, logits, end_scale, gt, temperature)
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
                        help="score the agents of every N-th sample (scene window) with a scored agent, in the "
                             "split's order (default 1: every agent once); a window runs whole, so this "
                             "stride saves time where a stride over agents would not")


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
    result.update({"data": str(args.data), "data_manifest_sha256": manifest_sha256(args.data),
                   "split": args.split, "samples_in_split": len(samples),
                   "seconds": round(time.perf_counter() - t0, 2)})
    for group in [result["overall"], *result["by_level"].values(), *result["by_scene"].values()]:
        if group["count"] and any(v is None or not np.isfinite(v) for k, v in group.items() if k != "count"):
            raise ValueError(f"non-finite metric in {group}; the predictions contain NaN")
    print(f"{args.predictor} on {args.data} [{args.split}]: {result['overall']['count']} scored agents")
    print(format_table(result))
    if args.json:
        write_json_atomic(args.json, result)
        print(f"wrote {args.json} and {write_reliability(args.json, result)}", file=sys.stderr)
    return 0
