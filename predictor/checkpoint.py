"""Checkpoint files: model weights + config (+ optional training state), written atomically,
read with `torch.load(..., weights_only=True)` and checked against what the caller expects.

Reading validates, in this order, each failure a `CheckpointError` (predictor/errors.py) naming
the file and the problem: the recorded sha256 (given, or from a weights sidecar `<stem>.json`
next to the file, see `recorded_sha256`), the zip archive (CRC-32 of every member), the
payload (format tag, version, `model_config` fields with types and ranges, `stage` an int the
variant has, `state_dict` a mapping of names to finite tensors, `temperature` a finite number > 0,
1.0 where absent) and, when a model is built, the
weights' names, shapes and dtypes against that model.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
import zipfile
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import torch

from atomic_io import write_atomic
from predictor.config import LossConfig, ModelConfig
from predictor.errors import CheckpointError
from predictor.pioformer import Pioformer

CHECKPOINT_FORMAT = "pioformer-checkpoint"
CHECKPOINT_VERSION = 1
#: Payload key of the mode-probability temperature T (probabilities = softmax(logits / T)),
#: fitted by `pioformer calibrate`; a checkpoint without it has T = DEFAULT_TEMPERATURE.
TEMPERATURE_FIELD = "temperature"
DEFAULT_TEMPERATURE = 1.0


def check_temperature(path: str | os.PathLike, value: Any) -> float:
    """The temperature as a float, or a CheckpointError naming the field, the value and the fix."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise CheckpointError(f"checkpoint {path}: {TEMPERATURE_FIELD} is {value!r:.40}; expected a finite number > 0 "
                              "(the mode-probability temperature); re-fit it with `pioformer calibrate`")
    return float(value)


def checkpoint_temperature(path: str | os.PathLike, data: Mapping[str, Any]) -> float:
    """The temperature a loaded checkpoint records (DEFAULT_TEMPERATURE for one written before the field)."""
    return check_temperature(path, data.get(TEMPERATURE_FIELD, DEFAULT_TEMPERATURE))


def sha256_of(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _torch_save(obj: Any, tmp: str) -> None:
    # Through a Python file object: a write that finds the disk full then raises OSError(ENOSPC), which
    # atomic_io turns into DiskFullError naming the checkpoint (torch's own file writer raises a
    # RuntimeError that does not say why).
    with open(tmp, "wb") as fh:
        torch.save(obj, fh)


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """torch.save into `path` atomically (atomic_io.write_atomic): the old file stays whole until the new one is."""
    return write_atomic(path, lambda tmp: _torch_save(obj, tmp))


def save_checkpoint(path: str | os.PathLike, model: Pioformer, stage: int, metrics: Mapping[str, float] | None = None,
                    extra: Mapping[str, Any] | None = None, temperature: float = DEFAULT_TEMPERATURE,
                    loss_config: LossConfig | None = None) -> Path:
    """Weights (CPU tensors) + model config + stage + metrics + the mode-probability temperature
    (TEMPERATURE_FIELD) + the loss config trained with, if given (+ `extra`: plain data / tensors only)."""
    check_temperature(path, temperature)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    payload = {
        "format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "model_config": model.cfg.to_dict(),
        "stage": int(stage), "state_dict": state, "metrics": dict(metrics or {}), TEMPERATURE_FIELD: float(temperature),
    }
    if loss_config is not None:
        payload["loss_config"] = asdict(loss_config)
    payload.update(extra or {})
    return atomic_torch_save(payload, path)


#: Suffix added to a checkpoint that was refused on resume (read_newest_good): kept for a look, never
#: resumed from nor rotated over the previous good one.
REFUSED_SUFFIX = ".refused"


def save_keeping_previous(path: str | os.PathLike, previous: str | os.PathLike, model: Pioformer, stage: int,
                          **kwargs: Any) -> Path:
    """save_checkpoint into `path` (its keyword arguments in `kwargs`), the checkpoint it replaces
    moved to `previous` first: a kill or a full disk at any point leaves the newest whole checkpoint
    in `path` or, between the move and the write, in `previous`; a `path` damaged later still leaves
    `previous` to resume from (read_newest_good)."""
    path = Path(path)
    if path.is_file():
        os.replace(path, previous)
    return save_checkpoint(path, model, stage, **kwargs)


def _refuse(path: Path, reason: str) -> None:
    """Name a refused checkpoint on stderr and move it aside (path + REFUSED_SUFFIX)."""
    import sys

    aside = path.with_name(path.name + REFUSED_SUFFIX)
    os.replace(path, aside)
    print(f"warning: {reason}; refused and moved to {aside}", file=sys.stderr)


def read_newest_good(paths: Sequence[str | os.PathLike], required: Sequence[str],
                     order: str) -> tuple[Path, dict[str, Any]] | None:
    """Of the checkpoints in `paths` that exist, the one that reads (read_checkpoint) with every
    `required` key and the largest `order` value (the first of `paths` on a tie): (its path, its
    dict). Each one refused (corrupted, truncated, lacking a key) is named on stderr and moved aside
    (REFUSED_SUFFIX). None when none exists; CheckpointError, naming each and why, when every one
    that exists is refused."""
    good: list[tuple[Path, dict[str, Any]]] = []
    reasons = []
    for path in (Path(p) for p in paths):
        if not path.is_file():
            continue
        try:
            data = read_checkpoint(path)
            absent = [k for k in required if k not in data]
            if absent:
                raise CheckpointError(f"checkpoint {path} lacks {', '.join(absent)}: it is not a resume state")
        except CheckpointError as exc:
            reasons.append(str(exc))
            _refuse(path, str(exc))
            continue
        good.append((path, data))
    if good:
        return max(good, key=lambda found: found[1][order])
    if reasons:
        raise CheckpointError(f"no readable checkpoint to resume from ({'; '.join(reasons)}); each was moved "
                              f"aside ({REFUSED_SUFFIX}): run the same command again to train from the start")
    return None


#: Keys of a weights sidecar (`<stem>.json`, written by predictor/export.py) and their types.
SIDECAR_FIELDS = {"file": str, "sha256": str, "model_config": dict, "stage": int}
_JSON_TYPE_NAMES = {str: "string", dict: "object", int: "integer"}
SHA256_PATTERN = re.compile(r"[0-9a-f]{64}")


def read_sidecar(meta_path: str | os.PathLike) -> dict[str, Any]:
    """A weights sidecar JSON, its format checked (SIDECAR_FIELDS, a 64-digit hex sha256)."""
    meta_path = Path(meta_path)
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f"weights sidecar {meta_path} cannot be read ({type(exc).__name__}: {exc}); "
                              "re-install the weights or re-export them") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"weights sidecar {meta_path} holds a JSON {type(meta).__name__}, expected an object")
    for key, kind in SIDECAR_FIELDS.items():
        value = meta.get(key)
        if not isinstance(value, kind) or isinstance(value, bool):
            raise CheckpointError(f"weights sidecar {meta_path}: {key} is {value!r:.60}, expected a JSON "
                                  f"{_JSON_TYPE_NAMES[kind]}")
    if not SHA256_PATTERN.fullmatch(meta["sha256"]):
        raise CheckpointError(f"weights sidecar {meta_path}: sha256 {meta['sha256']!r:.80} is not 64 lower-case hex digits")
    return meta


def recorded_sha256(path: str | os.PathLike) -> str | None:
    """The sha256 recorded for a checkpoint file: that of a sidecar `<stem>.json` beside it whose
    "file" names it (shipped and exported weights), else None (run checkpoints record none; their
    zip CRCs are still checked)."""
    path = Path(path)
    meta_path = path.with_suffix(".json")
    if not meta_path.is_file():
        return None
    try:
        names_it = json.loads(meta_path.read_text()).get("file") == path.name
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        names_it = True  # a damaged sidecar: read_sidecar says what is wrong with it
    return read_sidecar(meta_path)["sha256"] if names_it else None


def check_zip(path: Path) -> None:
    """The checkpoint is a zip archive (torch >= 1.6 format) whose members all match their CRC-32."""
    try:
        with zipfile.ZipFile(path) as zf:
            bad = zf.testzip()
    except Exception as exc:  # noqa: BLE001 - BadZipFile, OSError, EOFError, struct / zlib errors: all damage
        raise CheckpointError(f"checkpoint {path} is corrupted or truncated: not a readable zip archive "
                              f"({type(exc).__name__}: {str(exc)[:200]}); re-train it or copy it again") from None
    if bad is not None:
        raise CheckpointError(f"checkpoint {path} is corrupted: member {bad!r} fails its CRC-32 check; "
                              "re-train it or copy it again")


def valid_stages(cfg: ModelConfig) -> tuple[int, ...]:
    """The stages a model of `cfg` can run (1: CTN; 2: + TPN; 3: + PRN), as Pioformer.max_stage."""
    return tuple(range(1, (3 if cfg.use_prn else 2 if cfg.use_tpn else 1) + 1))


def check_payload(path: Path, data: Any) -> ModelConfig:
    """Format tag, version, model config, stage and state dict of a loaded checkpoint; its config."""
    if not isinstance(data, dict) or data.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a pioformer checkpoint (no format tag {CHECKPOINT_FORMAT!r})")
    if data.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"checkpoint {path} has version {data.get('version')!r}, this code reads {CHECKPOINT_VERSION}")
    raw_cfg = data.get("model_config")
    if not isinstance(raw_cfg, dict):
        raise CheckpointError(f"checkpoint {path}: model_config is {type(raw_cfg).__name__}, expected a dict of "
                              "ModelConfig fields")
    absent = [f.name for f in fields(ModelConfig) if f.name not in raw_cfg]
    if absent:  # a default filled in silently could build another model than the one trained
        raise CheckpointError(f"checkpoint {path}: model_config lacks {', '.join(absent)}; expected every "
                              "ModelConfig field (is it from another version?)")
    try:
        cfg = ModelConfig.from_dict(raw_cfg)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} has an invalid model_config: {exc}") from None
    stage = data.get("stage")
    if isinstance(stage, bool) or not isinstance(stage, int) or stage not in valid_stages(cfg):
        raise CheckpointError(f"checkpoint {path}: stage is {stage!r:.40} ({type(stage).__name__}), expected an int "
                              f"in {valid_stages(cfg)} for variant {cfg.variant!r}")
    state = data.get("state_dict")
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {path}: state_dict is {type(state).__name__}, expected a dict of "
                              "parameter names to tensors")
    for key, value in state.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise CheckpointError(f"checkpoint {path}: state_dict entry {key!r:.60} is {type(value).__name__}, "
                                  "expected a tensor under a string name")
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            raise CheckpointError(f"checkpoint {path}: weight {key} holds NaN or inf; the training diverged "
                                  "or the file is damaged")
    checkpoint_temperature(path, data)
    return cfg


def read_checkpoint(path: str | os.PathLike, expected_sha256: str | None = None) -> dict[str, Any]:
    """Load a checkpoint dict safely (weights_only) after its checksum (if given) and zip CRCs are
    checked, then check its payload (`check_payload`)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} not found")
    if expected_sha256 is not None:
        actual = sha256_of(path)
        if actual != expected_sha256:
            raise CheckpointError(
                f"checkpoint {path} is corrupted: sha256 {actual[:16]}... does not match the recorded "
                f"{expected_sha256[:16]}...; re-install or re-train it")
    check_zip(path)
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - bad pickle, unsafe globals ...
        raise CheckpointError(f"checkpoint {path} cannot be read ({type(exc).__name__}: {str(exc)[:200]}); "
                              "it is corrupted or not a pioformer checkpoint") from None
    check_payload(path, data)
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
    """A Pioformer built from the checkpoint's config, weights loaded strictly; (model, checkpoint dict).
    Without `expected_sha256`, the sha256 recorded in a sidecar beside the file (if any) is checked."""
    if expected_sha256 is None:
        expected_sha256 = recorded_sha256(path)
    data = read_checkpoint(path, expected_sha256)
    cfg = ModelConfig.from_dict(data["model_config"])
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
    dtype_diffs = [f"{k} {v.dtype} vs model {own[k].dtype}" for k, v in state.items()
                   if k in own and v.dtype != own[k].dtype]
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    problems = []
    if shape_diffs:
        problems.append("shape mismatch: " + ", ".join(shape_diffs[:4]))
    if dtype_diffs:
        problems.append("dtype mismatch: " + ", ".join(dtype_diffs[:4]))
    if strict and missing:
        problems.append(f"{len(missing)} missing weights (e.g. {', '.join(missing[:3])})")
    if strict and unexpected:
        problems.append(f"{len(unexpected)} unexpected weights (e.g. {', '.join(unexpected[:3])})")
    if problems:
        raise CheckpointError(f"checkpoint {path} does not fit the model: {'; '.join(problems)}")
    model.load_state_dict(dict(state), strict=strict)
