"""Inference: a trained Pioformer (or its CTN) behind the closed-loop `TrajectoryPredictor`
interface, and the shipped weights (`load_pretrained`)."""
from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from predictor.checkpoint import (DEFAULT_TEMPERATURE, check_temperature, checkpoint_temperature, load_model,
                                  read_sidecar, sha256_of)
from predictor.config import ModelConfig
from predictor.errors import CheckpointError, PredictorInputError
from predictor.data import collate, scene_tensors
from predictor.geometry import unrotate
from predictor.pioformer import Pioformer
from predictor.prediction import Prediction
from predictor.sample import HISTORY_STEPS

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
#: Environment variable naming another folder of weights in the shipped format (a .pt and its
#: .json per kind), e.g. a previous release's, to re-run a closed loop on the weights it used.
WEIGHTS_ENV = "PIOFORMER_SIM_WEIGHTS"
#: Shipped checkpoints: kind -> (weights file stem, variant, evaluation stage).
SHIPPED = {"pioformer": ("pioformer-64", "pioformer", 3), "ctn": ("ctn-64", "ctn", 1)}


#: The parts `compile_for_inference` compiles: the CTN's encoder and global interactor, which
#: carry nearly all of the per-edge work (README "Predictor", latency).
COMPILED_PARTS = ("local_encoder", "global_interactor")


def compile_for_inference(model: Pioformer) -> Pioformer:
    """Compile COMPILED_PARTS in place with torch.compile (inductor, dynamic shapes, so scenes of
    any size reuse the code); returns the model. Optional and never implicit: the first calls
    compile (tens of seconds on these cores), outputs differ from eager by float rounding (about
    1e-5 m), and the state dict keeps its keys, so checkpoints are unaffected."""
    for part in COMPILED_PARTS:
        getattr(model, part).compile(dynamic=True)
    return model


@dataclass
class PioformerPredictor:
    """`predict(scene)` -> world-frame Prediction; the auxiliary decoder is not run (unless the
    model is the CTN, whose auxiliary decoder is its output).

    `scales` are the Laplace scales of the proposals (main decoder, or the CTN's decoder) along
    each agent's own heading and its left normal, not rotated into the world frame. The mode
    probabilities are softmax(logits / temperature), the temperature the checkpoint records
    (`pioformer calibrate`; 1.0 leaves them as trained).
    """

    model: Pioformer
    stage: int
    name: str = "pioformer"
    device: str = "cpu"
    temperature: float = DEFAULT_TEMPERATURE

    def __post_init__(self) -> None:
        self.temperature = check_temperature(f"<{self.name} predictor>", self.temperature)
        self.model.eval().to(self.device)

    @torch.inference_mode()
    def predict(self, scene: Mapping[str, Any]) -> Prediction:
        cfg = self.model.cfg
        # validate_sample: dtypes, shapes, focal, NaN / inf at a valid step -> SampleError naming it
        tensors = scene_tensors(scene, cfg.local_radius, validate=True)
        n, k, f = tensors["positions"].shape[0], cfg.num_modes, cfg.future_steps
        traj = np.full((n, k, f, 2), np.nan)
        probs = np.full((n, k), np.nan)
        scales = np.full((n, k, f, 2), np.nan)
        predicted = tensors["predictable"].numpy().copy()
        if predicted.any():
            batch = collate([tensors]).to(self.device)
            loc, logits, scale = self.model(batch, stage=self.stage, need_aux=False).final()
            local = loc.transpose(0, 1).double().cpu()  # [N, K, F, 2]
            world = unrotate(local, batch.rot.double().cpu()) + batch.positions[:, HISTORY_STEPS - 1].double().cpu()[:, None, None]
            world = world.numpy() + tensors["origin"].numpy()
            p = torch.softmax(logits.double() / self.temperature, -1).cpu().numpy()
            s = scale.transpose(0, 1).double().cpu().numpy()
            traj[predicted], probs[predicted], scales[predicted] = world[predicted], p[predicted], s[predicted]
            if not (np.isfinite(traj[predicted]).all() and np.isfinite(probs[predicted]).all()):
                raise FloatingPointError("the model produced non-finite predictions for a finite scene")
        return Prediction(traj=traj, probs=probs, predicted=predicted, scales=scales)


def shipped_paths(kind: str) -> tuple[Path, Path]:
    if kind not in SHIPPED:
        raise PredictorInputError(f"unknown predictor kind {kind!r}; choose from {', '.join(SHIPPED)}")
    stem = SHIPPED[kind][0]
    folder = weights_dir()
    return folder / f"{stem}.pt", folder / f"{stem}.json"


def weights_dir() -> Path:
    """Where the shipped weights are read from: $PIOFORMER_SIM_WEIGHTS if set, else predictor/weights/."""
    value = os.environ.get(WEIGHTS_ENV)
    return Path(value) if value else WEIGHTS_DIR


def load_shipped_model(kind: str) -> tuple[Pioformer, dict[str, Any]]:
    """The shipped model of `kind`: its JSON's config and sha256 are checked against the file."""
    pt, meta_path = shipped_paths(kind)
    if not meta_path.is_file() or not pt.is_file():
        raise FileNotFoundError(f"shipped weights {pt.name} / {meta_path.name} not found in {pt.parent}; "
                                "train them (see README) or pass --checkpoint")
    meta = read_sidecar(meta_path)
    if meta["file"] != pt.name:
        raise CheckpointError(f"weights sidecar {meta_path} describes file {meta['file']!r}, expected {pt.name!r}")
    try:
        expected = ModelConfig.from_dict(meta["model_config"])
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"weights sidecar {meta_path} has an invalid model_config: {exc}") from None
    if expected.variant != SHIPPED[kind][1]:
        raise CheckpointError(f"{meta_path} describes variant {expected.variant!r}, expected {SHIPPED[kind][1]!r}")
    model, data = load_model(pt, expected=expected, expected_sha256=meta["sha256"])
    if data["stage"] != meta["stage"]:
        raise CheckpointError(f"{pt} has stage {data['stage']}, its sidecar {meta_path.name} records {meta['stage']}")
    return model, {"checkpoint": str(pt), "sha256": meta["sha256"], "stage": data["stage"],
                   "temperature": checkpoint_temperature(pt, data)}


def load_predictor_model(kind: str, checkpoint: str | None = None) -> tuple[Pioformer, dict[str, Any]]:
    """(model, info) for `pioformer evaluate`: the shipped weights, or a checkpoint file."""
    if checkpoint is None:
        return load_shipped_model(kind)
    model, data = load_model(checkpoint)  # zip CRCs, payload, weights; sha256 if a sidecar records one
    if kind == "pioformer" and model.cfg.variant == "ctn":
        raise CheckpointError(f"{checkpoint} is a CTN (variant 'ctn'); evaluate it with --predictor ctn")
    stage = 1 if kind == "ctn" else data["stage"]
    # The temperature belongs to the checkpoint's own last stage; the CTN output of a later-stage
    # checkpoint keeps its probabilities as trained.
    temperature = checkpoint_temperature(checkpoint, data) if stage == data["stage"] else DEFAULT_TEMPERATURE
    return model, {"checkpoint": str(checkpoint), "sha256": sha256_of(checkpoint), "stage": stage,
                   "temperature": temperature}


def load_pretrained(kind: str = "pioformer", device: str = "cpu", threads: int | None = None,
                    compile: bool = False) -> PioformerPredictor:
    """The shipped Pioformer-64 ("pioformer") or the equal-budget CTN baseline ("ctn");
    `compile=True`: `compile_for_inference`."""
    if threads:
        torch.set_num_threads(threads)
    model, info = load_shipped_model(kind)
    if compile:
        compile_for_inference(model)
    return PioformerPredictor(model=model, stage=info["stage"], name=kind, device=device,
                              temperature=info["temperature"])


def predictor_from_checkpoint(path: str, kind: str = "pioformer", device: str = "cpu",
                              compile: bool = False) -> PioformerPredictor:
    model, info = load_predictor_model(kind, path)
    if compile:
        compile_for_inference(model)
    return PioformerPredictor(model=model, stage=info["stage"], name=kind, device=device,
                              temperature=info["temperature"])
