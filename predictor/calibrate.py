"""`pioformer calibrate`: fit the mode-probability temperature of a checkpoint on a split.

One temperature T for all agents (Guo et al., 2017): the T in [0.05, 20] minimising the mean
negative log-likelihood of the best mode (smallest FDE) under softmax(logits / T), over the
scored agents of the split (labelled, future fully observed: the agents `pioformer evaluate`
scores; predictor/calibration.py `fit_temperature`). T is stored in the checkpoint's metadata
(`temperature`), which predict() and `pioformer evaluate` then apply; the weights are unchanged,
and so is which mode is on top. Fit on the validation split, report on the test split.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from atomic_io import write_text_atomic
from cli_values import int_at_least
from predictor.calibration import best_mode_by_fde, best_mode_nll, calibration_metrics, fit_temperature, log_softmax
from predictor.checkpoint import TEMPERATURE_FIELD, atomic_torch_save, check_temperature, read_checkpoint, recorded_sha256
from predictor.data import load_split
from predictor.manifest import manifest_sha256
from predictor.errors import PredictorInputError
from predictor.evaluate import load_for_evaluation, model_agent_logits, scorable_agents

PREDICTORS = ("pioformer", "ctn")


def fit_checkpoint_temperature(checkpoint: str, samples: list, predictor: str = "pioformer", batch_size: int = 32,
                               sample_stride: int = 1) -> dict[str, Any]:
    """The fitted temperature of `checkpoint` on `samples` and what it changes (best-mode NLL, ECE)."""
    chosen = scorable_agents(samples, sample_stride, what="fit a temperature on")
    model, meta = load_for_evaluation(predictor, checkpoint, None)
    own_stage = read_checkpoint(checkpoint)["stage"]
    if meta["stage"] != own_stage:
        raise PredictorInputError(f"--predictor {predictor} scores stage {meta['stage']} of {checkpoint}, a stage-"
                                  f"{own_stage} checkpoint; its temperature applies to its last stage: calibrate it "
                                  "with --predictor pioformer")
    traj, logits, _, gt = model_agent_logits(model, chosen, stage=meta["stage"], batch_size=batch_size)
    best = best_mode_by_fde(traj, gt)
    temperature = fit_temperature(logits, best)
    before = calibration_metrics(log_softmax(logits), best)
    after = calibration_metrics(log_softmax(logits, temperature), best)
    return {"temperature": temperature, "count": len(chosen), "sample_stride": sample_stride,
            "previous_temperature": meta["temperature"],
            "best_mode_nll_before": best_mode_nll(logits, best), "best_mode_nll_after": best_mode_nll(logits, best, temperature),
            "ECE_before": before["ECE"], "ECE_after": after["ECE"], "stage": meta["stage"]}


def write_temperature(source: str | Path, out: str | Path, temperature: float, fit: dict[str, Any]) -> Path:
    """`source`'s checkpoint with `temperature` in its metadata (and the fit under "calibration"), atomically at `out`."""
    data = read_checkpoint(source)
    data[TEMPERATURE_FIELD] = check_temperature(out, temperature)
    data["calibration"] = {k: v for k, v in fit.items() if k != "temperature"}
    return atomic_torch_save(data, out)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="dataset folder (manifest.json + shards)")
    parser.add_argument("--checkpoint", required=True, help="checkpoint .pt whose temperature is fitted")
    parser.add_argument("--split", default="val", help="split to fit on (default val; never the test split you report)")
    parser.add_argument("--predictor", choices=PREDICTORS, default="pioformer",
                        help="pioformer (the checkpoint's last stage) or ctn (its CTN output)")
    parser.add_argument("--out", default=None,
                        help="write the calibrated checkpoint here (default: rewrite --checkpoint in place; shipped "
                             "weights, whose sidecar records a sha256, need --out)")
    parser.add_argument("--json", default=None, help="write the fit (temperature, NLL and ECE before / after) here")
    parser.add_argument("--batch-size", type=int_at_least(1), default=32)
    parser.add_argument("--sample-stride", type=int_at_least(1), default=1, metavar="N",
                        help="fit on the scored agents of every N-th sample (scene window) of the split "
                             "(default 1: all)")
    parser.add_argument("--threads", type=int_at_least(1), default=2, help="torch CPU threads (default 2)")


def main(args: argparse.Namespace) -> int:
    import torch

    torch.set_num_threads(max(1, args.threads))
    out = Path(args.out) if args.out else Path(args.checkpoint)
    if out.is_file() and recorded_sha256(out) is not None:
        raise PredictorInputError(f"{out} has a sidecar recording its sha256 (shipped or exported weights); "
                                  "rewriting it would break that record: pass another --out for the calibrated copy")
    t0 = time.perf_counter()
    samples = load_split(args.data, args.split)
    fit = fit_checkpoint_temperature(args.checkpoint, samples, args.predictor, args.batch_size, args.sample_stride)
    fit.update({"data": str(args.data), "data_manifest_sha256": manifest_sha256(args.data),
                "split": args.split, "checkpoint": str(args.checkpoint),
                "seconds": round(time.perf_counter() - t0, 2)})
    write_temperature(args.checkpoint, out, fit["temperature"], fit)
    print(f"temperature {fit['temperature']:.4f} on {fit['count']} agents of {args.split}: best-mode NLL "
          f"{fit['best_mode_nll_before']:.4f} -> {fit['best_mode_nll_after']:.4f}, ECE {fit['ECE_before']:.4f} -> "
          f"{fit['ECE_after']:.4f}; wrote {out}")
    if args.json:
        write_text_atomic(args.json, json.dumps({**fit, "out": str(out)}, indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.json}", file=sys.stderr)
    return 0
