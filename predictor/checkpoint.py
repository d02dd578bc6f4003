"""Checkpoint files: model weights + config (+ optional training state), written atomically,
read with `torch.load(..., weights_only=True)` and checked against what the caller expects."""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Mapping

import torch

from predictor.atomic_io import write_atomic
from predictor.config import ModelConfig
from predictor.pioformer import Pioformer

CHECKPOINT_FORMAT = "pioformer-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint that cannot be used: unreadable, corrupted, or of another model."""


def sha256_of(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    return write_atomic(path, lambda tmp: torch.save(obj, tmp))


def save_checkpoint(path: str | os.PathLike, model: Pioformer, stage: int, metrics: Mapping[str, float] | None = None,
                    extra: Mapping[str, Any] | None = None) -> Path:
    """Weights (CPU tensors) + model config + stage + metrics (+ `extra`: plain data / tensors only)."""
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    payload = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model_config": model.cfg.to_dict(),
        "stage": int(stage), "state_dict": state, "metrics": dict(metrics or {}),
    }
    payload.update(extra or {})
    return atomic_torch_save(payload, path)


def read_checkpoint(path: str | os.PathLike, expected_sha256: str | None = None) -> dict[str, Any]:
    """Load a checkpoint dict safely (weights_only) and check its format (and checksum if given)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found")
    if expected_sha256 is not None:
        actual = sha256_of(path)
        if actual != expected_sha256:
            raise CheckpointError(
                f"checkpoint {path} is corrupted: sha256 {actual[:16]}... does not match the recorded "
                f"{expected_sha256[:16]}...; re-install or re-train it")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, bad pickle, unsafe globals ...
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {str(exc)[:200]}); "
                              "it is corrupted or not a pioformer checkpoint") from None
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a pioformer checkpoint (no format tag {CHECKPOINT_FORMAT!r})")
    if data.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path} has version {data.get('version')}, this code reads {CHECKPOINT_VERSION}")
    return data


def check_config(path: str | os.PathLike, found: ModelConfig, expected: ModelConfig | None = None,
                 embed_dim: int | None = None, variant: str | None = None) -> None:
    """Raise CheckpointError naming each field where the checkpoint differs from what was asked."""
    wanted: dict[str, Any] = {}
    if expected is not None:
        wanted.update(expected.to_dict())
    if embed_dim is not None:
        wanted["embed_dim"] = embed_dim
    if variant is not None:
        wanted["variant"] = variant
    have = found.to_dict()
    diffs = [f"{k}: checkpoint has {have[k]!r}, expected {v!r}" for k, v in wanted.items() if have.get(k) != v]
    if diffs:
        raise CheckpointError(f"checkpoint {path} is for another model ({'; '.join(diffs)})")


def load_model(path: str | os.PathLike, expected: ModelConfig | None = None, embed_dim: int | None = None,
               variant: str | None = None, expected_sha256: str | None = None) -> tuple[Pioformer, dict[str, Any]]:
    """A Pioformer built from the checkpoint's config, weights loaded strictly; (model, checkpoint dict)."""
    data = read_checkpoint(path, expected_sha256)
    try:
        cfg = ModelConfig.from_dict(data["model_config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise CheckpointError(f"checkpoint {path} has an invalid model config: {exc}") from None
    check_config(path, cfg, expected, embed_dim, variant)
    model = Pioformer(cfg)
    load_weights(model, data["state_dict"], path)
    return model, data


def load_weights(model: Pioformer, state: Mapping[str, torch.Tensor], path: str | os.PathLike = "<memory>",
                 strict: bool = True) -> None:
    """load_state_dict with a clear error naming missing / unexpected / mis-shaped weights."""
    own = model.state_dict()
    shape_diffs = [f"{k} {tuple(v.shape)} vs model {tuple(own[k].shape)}" for k, v in state.items()
                   if k in own and tuple(v.shape) != tuple(own[k].shape)]
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    problems = []
    if shape_diffs:
        problems.append("shape mismatch: " + ", ".join(shape_diffs[:4]))
    if strict and missing:
        problems.append(f"{len(missing)} missing weights (e.g. {', '.join(missing[:3])})")
    if strict and unexpected:
        problems.append(f"{len(unexpected)} unexpected weights (e.g. {', '.join(unexpected[:3])})")
    if problems:
        raise CheckpointError(f"checkpoint {path} does not fit the model: {'; '.join(problems)}")
    model.load_state_dict(dict(state), strict=strict)
