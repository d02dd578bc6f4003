"""Malformed inputs at every predictor boundary: checkpoints, weights sidecars, shards,
samples, model configs, and scenes far from the origin.

Each test generates many seeded damages (single ones and combinations) and asserts for each:
an error of the project's own type (predictor/errors.py) whose message names the problem, or
the same result as the undamaged input where the damage does not matter; never another
exception. Tiny models (TINY) keep it to a few seconds; only the integrity check of the shipped
weights touches predictor/weights/.
"""
from __future__ import annotations

import io
import json
import struct
import zipfile
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pytest
import torch

from predictor.baselines import ConstantVelocityPredictor
from predictor.checkpoint import (check_zip, load_model, read_checkpoint, read_sidecar, save_checkpoint,
                                  sha256_of)
from predictor.config import MODEL_FIXED_STEPS, MODEL_FLOAT_RANGES, MODEL_INT_MINIMUMS, ModelConfig
from predictor.data import scene_tensors
from predictor.errors import (CheckpointError, ConfigError, PredictorInputError, SampleError, ShardError)
from predictor.inference import PioformerPredictor, load_predictor_model, shipped_paths
from predictor.pioformer import Pioformer
from predictor.sample import HISTORY_STEPS, history_only, validate_sample
from predictor.shards import FORMAT_VERSION, check_shard, pack, read_shard, shard_bytes
from predictor.synthetic import synthetic_scene, write_synthetic_dataset
from tests.malformed import judge_outcome

TINY = dict(embed_dim=16, num_heads=2, num_temporal_layers=1, num_global_layers=1)
SEED = 14
#: [m] agreement of relative predictions between a scene and the same scene shifted far away.
SHIFT_TOLERANCE = 1e-3
FAR = 1e7  # [m]


@dataclass(frozen=True)
class Damage:
    """One kind of damage: what it does, the words an error about it must contain (any one of
    `names`), and whether the input stays usable (then the result must equal the undamaged one)."""

    what: str
    apply: Callable[[Any], Any]
    names: tuple[str, ...] = ()
    harmless: bool = False


def outcome(call: Callable[[], Any]) -> tuple[Any, PredictorInputError | None]:
    """(result, None) or (None, the project's error); any other exception propagates and fails the test."""
    try:
        return call(), None
    except PredictorInputError as exc:
        return None, exc


def judge(what: str, result: Any, error: PredictorInputError | None, names: tuple[str, ...], harmless: bool,
          same: Callable[[Any], bool]) -> str | None:
    """tests/malformed.py's rule, comparing `result` only when the input was accepted."""
    return judge_outcome(what, error, names, harmless, error is not None or same(result))


def combinations(damages: list[Damage], rng: np.random.Generator, count: int, most: int = 3) -> list[list[Damage]]:
    """Every damage alone, then `count` random combinations of 2..`most` distinct damages."""
    out = [[d] for d in damages]
    for _ in range(count):
        k = int(rng.integers(2, most + 1))
        out.append([damages[i] for i in rng.choice(len(damages), size=k, replace=False)])
    return out


def apply_all(group: list[Damage], undamaged: Any) -> tuple[Any, str, tuple[str, ...], bool]:
    """Apply the damages of `group` in turn: (damaged input, what, names, harmless). A damage that
    an earlier one made inapplicable (its field removed or retyped) is left out of the description."""
    damaged, applied = undamaged, []
    for d in group:
        try:
            damaged = d.apply(damaged)
        except (KeyError, IndexError, TypeError, ValueError):  # building the damage, not the code under test
            continue
        applied.append(d)
    what = " + ".join(d.what for d in applied)
    names = tuple(n for d in applied if not d.harmless for n in d.names)
    return damaged, what, names, all(d.harmless for d in applied)


def flip(data: bytes, positions: np.ndarray, rng: np.random.Generator) -> bytes:
    """`data` with the bytes at `positions` XOR-ed with a random non-zero byte (always changed)."""
    out = bytearray(data)
    for p in positions:
        out[int(p)] ^= int(rng.integers(1, 256))
    return bytes(out)


def member_data_ranges(data: bytes) -> list[tuple[str, int, int]]:
    """(name, first byte, end) of each zip member's stored data in the archive `data`."""
    ranges = []
    with zipfile.ZipFile(io.BytesIO(data)) as zf:
        for info in zf.infolist():
            name_len, extra_len = struct.unpack("<HH", data[info.header_offset + 26:info.header_offset + 30])
            start = info.header_offset + 30 + name_len + extra_len
            if info.compress_size:
                ranges.append((info.filename, start, start + info.compress_size))
    return ranges


def byte_damages(data: bytes, rng: np.random.Generator, truncations: int, flips: int, member_flips: int
                 ) -> list[tuple[str, bytes, bool]]:
    """(what, damaged bytes, must_fail): truncations and flips inside member data must be detected;
    random flips anywhere may land on bytes that do not matter (zip padding, timestamps)."""
    cases = [(f"truncated to {n} bytes", data[:n], True) for n in rng.integers(0, len(data), truncations)]
    for _ in range(flips):
        k = int(rng.choice([1, 3, 19]))
        cases.append((f"{k} bytes flipped anywhere", flip(data, rng.integers(0, len(data), k), rng), False))
    ranges = member_data_ranges(data)
    for _ in range(member_flips):
        name, start, end = ranges[int(rng.integers(len(ranges)))]
        k = min(19, end - start)
        cases.append((f"{k} bytes flipped in member {name}", flip(data, rng.choice(np.arange(start, end), k, replace=False), rng), True))
    return cases


# --------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def tiny_model() -> Pioformer:
    torch.manual_seed(SEED)
    return Pioformer(ModelConfig(**TINY)).eval()


@pytest.fixture(scope="module")
def checkpoint(tiny_model, tmp_path_factory):
    path = save_checkpoint(tmp_path_factory.mktemp("ckpt") / "tiny.pt", tiny_model, stage=3, metrics={"minFDE6": 1.0})
    return path, path.read_bytes(), read_checkpoint(path)


def same_model(reference: Pioformer) -> Callable[[Any], bool]:
    ref = reference.state_dict()

    def same(loaded: Any) -> bool:
        model = loaded[0]
        state = model.state_dict()
        return model.cfg == reference.cfg and state.keys() == ref.keys() and all(torch.equal(state[k], ref[k]) for k in ref)
    return same


# --------------------------------------------------------------------------- checkpoints: bytes
def test_damaged_checkpoint_bytes_are_detected(checkpoint, tiny_model, tmp_path):
    _, data, _ = checkpoint
    rng = np.random.default_rng(SEED)
    problems, detected = [], 0
    same = same_model(tiny_model)
    for i, (what, damaged, must_fail) in enumerate(byte_damages(data, rng, truncations=30, flips=50, member_flips=40)):
        path = tmp_path / f"d{i}.pt"
        path.write_bytes(damaged)
        result, error = outcome(lambda: load_predictor_model("pioformer", str(path)))
        detected += error is not None
        if must_fail and error is None:
            problems.append(f"{what}: not detected")
            continue
        if error is not None and str(path) not in str(error):
            problems.append(f"{what}: the error does not name the file: {error}")
        problem = judge(what, result, error, ("checkpoint",), False, same)
        if problem:
            problems.append(problem)
    assert not problems, "\n".join(problems)
    assert detected >= 70  # all 70 truncations / member flips, most random flips


def test_nineteen_bytes_flipped_in_a_tensor_fail_the_crc_check(checkpoint, tmp_path):
    """19 bytes flipped inside a tensor of the zip fail its CRC-32 check: without it the checkpoint would load
    and evaluate with other metrics."""
    _, data, _ = checkpoint
    name, start, end = max((r for r in member_data_ranges(data) if "/data/" in r[0]), key=lambda r: r[2] - r[1])
    path = tmp_path / "flipped.pt"
    path.write_bytes(flip(data, np.arange(start + 100, start + 119), np.random.default_rng(0)))
    with pytest.raises(CheckpointError, match=rf"flipped\.pt is corrupted: member .* fails its CRC-32 check"):
        load_predictor_model("pioformer", str(path))


# --------------------------------------------------------------------------- checkpoints: payload
def _parent(payload: Any, path: tuple) -> dict | None:
    """The dict holding path[-1], or None where an earlier damage removed or replaced a container."""
    target = payload
    for key in path[:-1]:
        target = target.get(key) if isinstance(target, dict) else None
    return target if isinstance(target, dict) else None


def _set(path: tuple, value: Any) -> Callable[[dict], dict]:
    def apply(payload: dict) -> dict:
        parent = _parent(payload, path)
        if parent is not None:
            parent[path[-1]] = value
        return payload
    return apply


def _drop(path: tuple) -> Callable[[dict], dict]:
    def apply(payload: dict) -> dict:
        parent = _parent(payload, path)
        if parent is not None:
            parent.pop(path[-1], None)
        return payload
    return apply


def _edit_weight(edit: Callable[[torch.Tensor], torch.Tensor], key: str = "aux_decoder.pi.6.bias") -> Callable[[dict], dict]:
    def apply(payload: dict) -> dict:
        state = _parent(payload, ("state_dict", key))
        if state is not None and isinstance(state.get(key), torch.Tensor):
            state[key] = edit(state[key])
        return payload
    return apply


def _nan_weight(t: torch.Tensor) -> torch.Tensor:
    t = t.clone()
    t.view(-1)[0] = float("nan")
    return t


CONFIG_DAMAGES = [
    ("num_heads", 0, ("num_heads",)), ("num_heads", -2, ("num_heads",)), ("num_heads", 3, ("num_heads",)),
    ("embed_dim", -8, ("embed_dim",)), ("embed_dim", 0, ("embed_dim",)), ("embed_dim", 15, ("embed_dim",)),
    ("embed_dim", "16", ("embed_dim",)), ("embed_dim", 16.0, ("embed_dim",)), ("embed_dim", None, ("embed_dim",)),
    ("embed_dim", True, ("embed_dim",)), ("dropout", float("nan"), ("dropout",)), ("dropout", 1.5, ("dropout",)),
    ("dropout", -0.1, ("dropout",)), ("dropout", "0.1", ("dropout",)), ("local_radius", 0.0, ("local_radius",)),
    ("local_radius", float("inf"), ("local_radius",)), ("history_steps", 10, ("history_steps",)),
    ("future_steps", 0, ("future_steps",)), ("num_modes", 0, ("num_modes",)), ("min_scale", -1.0, ("min_scale",)),
    ("refine_global_layers", 5, ("refine_global_layers",)), ("num_temporal_layers", 0, ("num_temporal_layers",)),
    ("variant", "transformer", ("variant",)), ("hyperedge_search", "sideways", ("hyperedge_search",)),
    ("trajectory_param", 3, ("trajectory_param",)), ("hyperedge_size", 1, ("hyperedge_size",)),
    ("position_scale", 0.0, ("position_scale",)), ("refine_neighbours", -1, ("refine_neighbours",)),
]


def payload_damages() -> list[Damage]:
    damages = [Damage(f"model_config.{k} = {v!r}", _set(("model_config", k), v), names) for k, v, names in CONFIG_DAMAGES]
    damages += [
        Damage("model_config.foo added", _set(("model_config", "foo"), 1), ("foo",)),
        Damage("model_config.num_heads removed", _drop(("model_config", "num_heads")), ("num_heads",)),
        Damage("model_config removed", _drop(("model_config",)), ("model_config",)),
        Damage("model_config a list", _set(("model_config",), [1, 2]), ("model_config",)),
        Damage("model_config a string", _set(("model_config",), "pioformer"), ("model_config",)),
    ]
    for stage in ("abc", 0, 4, 2.5, None, True, [3], "3", -1):
        damages.append(Damage(f"stage = {stage!r}", _set(("stage",), stage), ("stage",)))
    damages += [
        Damage("state_dict removed", _drop(("state_dict",)), ("state_dict",)),
        Damage("state_dict a tensor", _set(("state_dict",), torch.zeros(3)), ("state_dict",)),
        Damage("state_dict a list", _set(("state_dict",), [torch.zeros(3)]), ("state_dict",)),
        Damage("state_dict None", _set(("state_dict",), None), ("state_dict",)),
        Damage("a weight a string", _set(("state_dict", "aux_decoder.pi.6.bias"), "w"), ("aux_decoder.pi.6.bias",)),
        Damage("a weight an int", _set(("state_dict", "aux_decoder.pi.6.bias"), 3), ("aux_decoder.pi.6.bias",)),
        Damage("a weight under an int key", _set(("state_dict", 7), torch.zeros(1)), ("state_dict entry 7",)),
        Damage("a weight removed", _drop(("state_dict", "aux_decoder.pi.6.bias")), ("missing weights",)),
        Damage("a weight added", _set(("state_dict", "extra.weight"), torch.zeros(2)), ("unexpected weights",)),
        Damage("a weight reshaped", _edit_weight(lambda t: torch.zeros(t.numel() + 1)), ("shape mismatch",)),
        Damage("a weight float64", _edit_weight(lambda t: t.double()), ("dtype mismatch",)),
        Damage("a weight NaN", _edit_weight(_nan_weight), ("NaN or inf",)),
        Damage("a weight inf", _edit_weight(lambda t: t + float("inf")), ("NaN or inf",)),
        Damage("format tag removed", _drop(("format",)), ("format tag",)),
        Damage("format tag changed", _set(("format",), "hivt"), ("format tag",)),
        Damage("version 2", _set(("version",), 2), ("version",)),
        Damage("version '1'", _set(("version",), "1"), ("version",)),
        Damage("extra top-level key", _set(("notes",), "trained at 2 a.m."), harmless=True),
        Damage("metrics changed", _set(("metrics",), {"minFDE6": 0.1}), harmless=True),
    ]
    return damages


def test_damaged_checkpoint_payloads_name_the_problem(checkpoint, tiny_model, tmp_path):
    _, _, payload = checkpoint
    rng = np.random.default_rng(SEED + 1)
    problems = []
    same = same_model(tiny_model)
    groups = combinations(payload_damages(), rng, count=80)
    # whole-payload replacements, alone (nothing of the dict is left to damage further)
    for whole in ([1, 2], torch.zeros(4), "checkpoint", None, {"format": "pioformer-checkpoint"}):
        groups.append([Damage(f"payload = {type(whole).__name__}", lambda _p, w=whole: w, ("pioformer checkpoint", "version"))])
    for i, group in enumerate(groups):
        # a copy of the containers; damages replace tensors, never edit them in place
        fresh = {**payload, "model_config": dict(payload["model_config"]), "state_dict": dict(payload["state_dict"])}
        damaged, what, names, harmless = apply_all(group, fresh)
        path = tmp_path / f"p{i}.pt"
        torch.save(damaged, path)
        result, error = outcome(lambda: load_model(path))
        problem = judge(what, result, error, names, harmless, same)
        if problem:
            problems.append(problem)
    assert len(groups) >= 140
    assert not problems, "\n".join(problems)


def test_the_issue_checkpoint_cases(checkpoint, tmp_path):
    """num_heads 0, embed_dim -8, no state_dict, a tensor as state_dict, stage 'abc': each a CheckpointError."""
    _, _, payload = checkpoint
    cases = {
        "num_heads": _set(("model_config", "num_heads"), 0), "embed_dim": _set(("model_config", "embed_dim"), -8),
        "state_dict is NoneType": _drop(("state_dict",)), "state_dict is Tensor": _set(("state_dict",), torch.ones(2)),
        "stage is 'abc'": _set(("stage",), "abc"),
    }
    for expected, damage in cases.items():
        torch.save(damage({**payload, "model_config": dict(payload["model_config"])}), tmp_path / "c.pt")
        with pytest.raises(CheckpointError, match=expected):
            load_predictor_model("pioformer", str(tmp_path / "c.pt"))


def test_stage_must_exist_in_the_variant(tmp_path):
    ctn = Pioformer(ModelConfig(variant="ctn", **TINY))
    payload = read_checkpoint(save_checkpoint(tmp_path / "ctn.pt", ctn, stage=1))
    torch.save(_set(("stage",), 3)(payload), tmp_path / "ctn3.pt")
    with pytest.raises(CheckpointError, match=r"stage is 3 .* in \(1,\) for variant 'ctn'"):
        load_model(tmp_path / "ctn3.pt")


# --------------------------------------------------------------------------- checkpoints: sidecars
def test_sidecar_sha256_and_format_are_checked(checkpoint, tiny_model, tmp_path):
    """A `--checkpoint` file with a sidecar `<stem>.json` (exported weights) has its sha256 checked."""
    path, data, _ = checkpoint
    good = {"kind": "pioformer", "file": "w.pt", "sha256": sha256_of(path), "model_config": tiny_model.cfg.to_dict(), "stage": 3}
    (tmp_path / "w.pt").write_bytes(data)
    meta_path = tmp_path / "w.json"
    same = same_model(tiny_model)
    cases = [
        ("undamaged", json.dumps(good), (), True),
        ("sha256 of another file", json.dumps({**good, "sha256": "ab" * 32}), ("sha256",), False),
        ("sha256 not hex", json.dumps({**good, "sha256": "xyz"}), ("sha256",), False),
        ("sha256 upper case", json.dumps({**good, "sha256": good["sha256"].upper()}), ("sha256",), False),
        ("sha256 missing", json.dumps({k: v for k, v in good.items() if k != "sha256"}), ("sha256",), False),
        ("sha256 a number", json.dumps({**good, "sha256": 5}), ("sha256",), False),
        ("stage a string", json.dumps({**good, "stage": "3"}), ("stage",), False),
        ("model_config a list", json.dumps({**good, "model_config": [1]}), ("model_config",), False),
        ("truncated JSON", json.dumps(good)[:40], ("sidecar",), False),
        ("a JSON list", "[1, 2]", ("object",), False),
        ("empty file", "", ("sidecar",), False),
        ("not UTF-8", "\udcff", ("sidecar",), False),
        ("describes another file", json.dumps({**good, "file": "other.pt", "sha256": "0" * 64}), (), True),
    ]
    problems = []
    for what, text, names, harmless in cases:
        meta_path.write_bytes(text.encode("utf-8", "surrogateescape"))
        result, error = outcome(lambda: load_predictor_model("pioformer", str(tmp_path / "w.pt")))
        problem = judge(what, result, error, names, harmless, same)
        if problem:
            problems.append(problem)
    assert not problems, "\n".join(problems)


def test_shipped_weights_pass_their_integrity_checks():
    """The one check on the shipped files: sidecar format, recorded sha256, zip CRCs."""
    checked = 0
    for kind in ("pioformer", "ctn"):
        pt, meta_path = shipped_paths(kind)
        if not pt.exists():
            continue
        meta = read_sidecar(meta_path)
        assert meta["file"] == pt.name and meta["sha256"] == sha256_of(pt)
        check_zip(pt)
        checked += 1
    if not checked:
        pytest.skip("no shipped weights in this checkout")


# --------------------------------------------------------------------------- model config
def test_model_config_ranges_raise_config_errors_naming_the_field():
    problems = []
    # the numeric fields check_model_config_ranges owns (refine_global_layers' upper bound is older)
    numeric = (set(MODEL_INT_MINIMUMS) | set(MODEL_FIXED_STEPS) | set(MODEL_FLOAT_RANGES)) - {"refine_global_layers"}
    for key, value, names in [c for c in CONFIG_DAMAGES if c[0] in numeric]:
        _, error = outcome(lambda: ModelConfig(**{**TINY, key: value}))
        if error is None:
            problems.append(f"{key}={value!r} accepted")
        elif not any(n in str(error) for n in names):
            problems.append(f"{key}={value!r}: {error}")
    assert not problems, "\n".join(problems)
    with pytest.raises(ConfigError, match=r"ModelConfig\.num_heads is 0 \(int\); expected an integer >= 1"):
        ModelConfig(num_heads=0)


# --------------------------------------------------------------------------- shards
def _shard_samples() -> list[dict]:
    samples = [synthetic_scene(n, seed=SEED + n) for n in (3, 5, 4)]
    samples[1]["agent_valid"][2, :7] = False  # invalid steps to damage harmlessly
    samples[1]["agent_pos"][2, :7] = 0.0
    samples[1]["agent_heading"][2, :7] = 0.0
    return samples


def _write_raw(path, arrays: dict[str, np.ndarray]) -> None:
    """A shard-like zip of `.npy` members with whatever arrays (object ones pickled)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, arr in arrays.items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.asanyarray(arr), allow_pickle=True)
            zf.writestr(name + ".npy", buf.getvalue())


def _write_then(path, arrays: dict[str, np.ndarray]):
    _write_raw(path, arrays)
    return path


def _base_arrays(samples) -> dict[str, np.ndarray]:
    arrays = {"format_version": np.array(FORMAT_VERSION, np.int64), "meta": np.array(json.dumps({"split": "test"}))}
    arrays.update(pack(samples))
    return arrays


def _with(key: str, make: Callable[[np.ndarray], Any]) -> Callable[[dict], dict]:
    def apply(arrays: dict) -> dict:
        arrays[key] = make(arrays[key])
        return arrays
    return apply


def _without(key: str) -> Callable[[dict], dict]:
    def apply(arrays: dict) -> dict:
        arrays.pop(key, None)
        return arrays
    return apply


def _at(key: str, index: tuple, value: float) -> Callable[[dict], dict]:
    def apply(arrays: dict) -> dict:
        arr = arrays[key].copy()
        arr[index] = value
        arrays[key] = arr
        return arrays
    return apply


def shard_damages(samples) -> list[Damage]:
    a = _base_arrays(samples)
    row_s1_a0 = int(a["agent_offsets"][1])  # sample 1, agent 0 (focal): valid at every step
    row_s1_a2 = row_s1_a0 + 2  # sample 1, agent 2: invalid at steps 0..6
    d = [
        Damage("agent_pos 2-D", _with("agent_pos", lambda x: x.reshape(x.shape[0], -1)), ("agent_pos",)),
        Damage("agent_pos int", _with("agent_pos", lambda x: x.astype(np.int64)), ("agent_pos",)),
        Damage("agent_pos str", _with("agent_pos", lambda x: x.astype(str)), ("agent_pos",)),
        Damage("agent_pos object", _with("agent_pos", lambda x: x.astype(object)), ("agent_pos", "pickled")),
        Damage("agent_pos bool", _with("agent_pos", lambda x: x > 0), ("agent_pos",)),
        Damage("agent_pos 30 steps", _with("agent_pos", lambda x: x[:, :30]), ("agent_pos", "steps")),
        Damage("agent_pos width 3", _with("agent_pos", lambda x: np.concatenate([x, x[..., :1]], -1)), ("agent_pos",)),
        Damage("agent_heading [A]", _with("agent_heading", lambda x: x[:, 0]), ("agent_heading",)),
        Damage("agent_heading 20 steps", _with("agent_heading", lambda x: x[:, :20]), ("agent_heading",)),
        Damage("agent_valid int8", _with("agent_valid", lambda x: x.astype(np.int8)), ("agent_valid",)),
        Damage("agent_valid float", _with("agent_valid", lambda x: x.astype(np.float32)), ("agent_valid",)),
        Damage("agent_size [A, 3]", _with("agent_size", lambda x: np.zeros((x.shape[0], 3), np.float32)), ("agent_size",)),
        Damage("agent_id float", _with("agent_id", lambda x: x.astype(np.float64)), ("agent_id",)),
        Damage("agent_type one row short", _with("agent_type", lambda x: x[:-1]), ("agent_type",)),
        Damage("lane_attr width 4", _with("lane_attr", lambda x: x[:, :4]), ("lane",)),
        Damage("lane_vec one row short", _with("lane_vec", lambda x: x[:-1]), ("lane",)),
        Damage("lane_index out of the pool", _at("lane_index", (0,), 10 ** 6), ("lane_index",)),
        Damage("lane_index negative", _at("lane_index", (0,), -1), ("lane_index",)),
        Damage("lane_index float", _with("lane_index", lambda x: x.astype(np.float32)), ("lane_index",)),
        Damage("agent_offsets decreasing", _at("agent_offsets", (1,), 100), ("agent_offsets", "offsets")),
        Damage("agent_offsets not from 0", _at("agent_offsets", (0,), 1), ("agent_offsets",)),
        Damage("agent_offsets 2-D", _with("agent_offsets", lambda x: x[None]), ("agent_offsets",)),
        Damage("agent_offsets empty", _with("agent_offsets", lambda x: x[:0]), ("agent_offsets",)),
        Damage("agent_offsets float", _with("agent_offsets", lambda x: x.astype(np.float64)), ("agent_offsets",)),
        Damage("lane_offsets short", _with("lane_offsets", lambda x: x[:-1]), ("lane_offsets",)),
        Damage("focal out of range", _at("focal", (1,), 99), ("focal",)),
        Damage("focal negative", _at("focal", (0,), -1), ("focal",)),
        Damage("focal float", _with("focal", lambda x: x.astype(np.float64)), ("focal",)),
        Damage("level 2-D", _with("level", lambda x: x[:, None]), ("level",)),
        Damage("scene int", _with("scene", lambda x: np.arange(len(x))), ("scene",)),
        Damage("format_version 2", _with("format_version", lambda x: np.array(FORMAT_VERSION + 1)), ("format version",)),
        Damage("format_version [1]", _with("format_version", lambda x: np.array([FORMAT_VERSION])), ("format_version",)),
        Damage("format_version str", _with("format_version", lambda x: np.array("1")), ("format_version",)),
        Damage("meta invalid JSON", _with("meta", lambda x: np.array("{split: test")), ("meta",)),
        Damage("meta a JSON list", _with("meta", lambda x: np.array("[1]")), ("meta",)),
        Damage("meta bytes", _with("meta", lambda x: np.array(b"{}")), ("meta",)),
        Damage("NaN position at a valid step", _at("agent_pos", (row_s1_a0, 12, 0), np.nan),
               ("sample 1: agent_pos of agent 0 (id 0) at step 12, a valid step, is not finite",)),
        Damage("inf heading at a valid step", _at("agent_heading", (0, 30), np.inf),
               ("sample 0: agent_heading of agent 0 (id 0) at step 30, a valid step, is not finite",)),
        Damage("huge position at a valid step", _at("agent_pos", (0, 3, 1), 1e20), ("beyond",)),
        Damage("NaN in the lane pool", _at("lane_start", (4, 1), np.nan), ("lane_start",)),
        Damage("NaN position at an invalid step", _at("agent_pos", (row_s1_a2, 3, 1), np.nan), harmless=True),
        Damage("inf heading at an invalid step", _at("agent_heading", (row_s1_a2, 5), -np.inf), harmless=True),
        Damage("an extra array", lambda x: {**x, "notes": np.array("hello")}, harmless=True),
    ]
    d += [Damage(f"{key} missing", _without(key), ("missing arrays", "format_version")) for key in a if key != "meta"]
    return d


def _predictions_equal(a: dict, b: dict, predictors) -> bool:
    for p in predictors:
        pa, pb = p.predict(history_only(a)), p.predict(history_only(b))
        if not (np.array_equal(pa.traj, pb.traj, equal_nan=True) and np.array_equal(pa.probs, pb.probs, equal_nan=True)):
            return False
    return True


def test_damaged_shards_name_the_problem(tiny_model, tmp_path):
    samples = _shard_samples()
    reference = _base_arrays(samples)
    predictors = (ConstantVelocityPredictor(), PioformerPredictor(model=tiny_model, stage=3))
    undamaged = read_shard(_write_then(tmp_path / "ok.npz", reference))

    def same(shard) -> bool:
        return len(shard) == len(undamaged) and all(_predictions_equal(shard[i], undamaged[i], predictors)
                                                    for i in range(len(shard)))

    problems = []
    groups = combinations(shard_damages(samples), np.random.default_rng(SEED + 2), count=100)
    for i, group in enumerate(groups):
        arrays, what, names, harmless = apply_all(group, dict(reference))
        path = _write_then(tmp_path / f"s{i}.npz", arrays)
        result, error = outcome(lambda: read_shard(path))
        if error is not None and str(path) not in str(error):
            problems.append(f"{what}: the error does not name the file: {error}")
        problem = judge(what, result, error, names, harmless, same)
        if check_shard(path) != (error is None):
            problem = f"{what}: check_shard disagrees with read_shard"
        if problem:
            problems.append(problem)
    assert len(groups) > 150
    assert not problems, "\n".join(problems)


def test_damaged_shard_bytes_are_detected(tmp_path):
    data = shard_bytes(_shard_samples(), {"split": "test"})
    (tmp_path / "ok.npz").write_bytes(data)
    reference = read_shard(tmp_path / "ok.npz")
    rng = np.random.default_rng(SEED + 3)

    def same(shard) -> bool:
        return shard.meta == reference.meta and shard.arrays.keys() == reference.arrays.keys() and all(
            np.array_equal(shard.arrays[k], reference.arrays[k]) for k in reference.arrays)

    problems = []
    for i, (what, damaged, must_fail) in enumerate(byte_damages(data, rng, truncations=30, flips=50, member_flips=30)):
        path = tmp_path / f"b{i}.npz"
        path.write_bytes(damaged)
        result, error = outcome(lambda: read_shard(path))
        if must_fail and error is None:
            problems.append(f"{what}: not detected")
        elif error is not None and str(path) not in str(error):
            problems.append(f"{what}: the error does not name the file: {error}")
        else:
            problem = judge(what, result, error, ("shard",), False, same)
            if problem:
                problems.append(problem)
    assert not problems, "\n".join(problems)


def test_tensor_path_rejects_nan_at_a_valid_step_naming_the_sample():
    """The evaluate / training path (scene_tensors without full validation) refuses a NaN at a valid step
    instead of turning it into 0."""
    sample = synthetic_scene(4, seed=2)
    sample["agent_pos"][1, 33, 0] = np.nan
    with pytest.raises(SampleError, match=r"scene synthetic, seed 2, t0 0\): agent_pos of agent 1 \(id 1\) at step 33, a valid step, is not finite"):
        scene_tensors(sample, 50.0, validate=False)
    sample["agent_valid"][1, 33] = False  # the same NaN at an invalid step is ignored
    scene_tensors(sample, 50.0, validate=False)


def test_evaluate_rejects_a_nan_at_a_valid_step(tiny_model, checkpoint, tmp_path):
    """`pioformer evaluate` fails on a NaN at a valid step rather than exit 0 with other metrics."""
    import argparse

    from predictor import evaluate

    folder = tmp_path / "data"
    manifest = write_synthetic_dataset(folder, {"test": 4}, agents=(2, 4), per_shard=4)
    shard = folder / manifest["shards"][0]["path"]
    arrays = read_shard(shard).arrays
    samples = list(read_shard(shard))
    args = dict(data=str(folder), split="test", json=None, batch_size=4, threads=1, output_stage=None, sample_stride=1)
    for predictor, ckpt in (("cv", None), ("pioformer", str(checkpoint[0]))):
        assert evaluate.main(argparse.Namespace(predictor=predictor, checkpoint=ckpt, **args)) == 0
    focal = int(arrays["focal"][2]) + int(arrays["agent_offsets"][2])
    arrays["agent_pos"][focal, HISTORY_STEPS + 4, 1] = np.nan  # sample 2's focal agent, a valid future step
    _write_raw(shard, {"format_version": np.array(FORMAT_VERSION), "meta": np.array("{}"), **arrays})
    for predictor, ckpt in (("cv", None), ("pioformer", str(checkpoint[0]))):
        with pytest.raises(ShardError, match=rf"sample 2: agent_pos of agent {int(arrays['focal'][2])} .* step 24"):
            evaluate.main(argparse.Namespace(predictor=predictor, checkpoint=ckpt, **args))
    samples[1] = {**samples[1], "agent_pos": samples[1]["agent_pos"].copy()}
    samples[1]["agent_pos"][int(samples[1]["focal"]), 3, 0] = np.inf  # in memory: the tensor path itself
    for predictor, ckpt in (("cv", None), ("pioformer", str(checkpoint[0]))):
        with pytest.raises(SampleError, match="agent_pos of agent .* at step 3, a valid step, is not finite"):
            evaluate.evaluate_samples(samples, predictor, ckpt)


# --------------------------------------------------------------------------- samples
def _set_key(key: str, value: Any) -> Callable[[dict], dict]:
    return lambda s: {**s, key: value}


def _map_key(key: str, make: Callable[[np.ndarray], Any]) -> Callable[[dict], dict]:
    return lambda s: {**s, key: make(np.asarray(s[key]))}


def _at_key(key: str, index: tuple, value: float) -> Callable[[dict], dict]:
    def apply(s: dict) -> dict:
        arr = np.array(s[key], copy=True)
        arr[index] = value
        return {**s, key: arr}
    return apply


def sample_damages(scene: dict) -> list[Damage]:
    n = len(scene["agent_id"])
    invalid = np.argwhere(~scene["agent_valid"])
    bad_agent, bad_step = (int(i) for i in invalid[0])
    cells = np.argwhere(scene["agent_valid"] & (np.arange(n) > 0)[:, None])  # valid steps of agents other than 0
    (a1, s1), (a2, s2), (a3, s3) = (tuple(int(i) for i in cells[k * len(cells) // 4]) for k in (1, 2, 3))
    d = [
        Damage("agent_pos object", _map_key("agent_pos", lambda x: x.astype(object)), ("agent_pos",)),
        Damage("agent_pos str", _map_key("agent_pos", lambda x: x.astype(str)), ("agent_pos",)),
        Damage("agent_pos complex", _map_key("agent_pos", lambda x: x.astype(complex)), ("agent_pos",)),
        Damage("agent_pos bool", _map_key("agent_pos", lambda x: x > 0), ("agent_pos",)),
        Damage("agent_pos ragged list", _map_key("agent_pos", lambda x: [x[0].tolist(), x[1, :5].tolist()]), ("agent_pos",)),
        Damage("agent_pos 2-D", _map_key("agent_pos", lambda x: x.reshape(n, -1)), ("agent_pos",)),
        Damage("agent_pos 4-D", _map_key("agent_pos", lambda x: x[None]), ("agent_pos",)),
        Damage("agent_pos width 3", _map_key("agent_pos", lambda x: np.concatenate([x, x[..., :1]], -1)), ("agent_pos",)),
        Damage("agent_pos 25 steps", _map_key("agent_pos", lambda x: np.concatenate([x, x[:, :5]], 1)), ("agent_pos", "steps")),
        Damage("agent_pos no agents", _map_key("agent_pos", lambda x: x[:0]), ("agent_pos",)),
        Damage("agent_heading str", _map_key("agent_heading", lambda x: x.astype(str)), ("agent_heading",)),
        Damage("agent_heading [N]", _map_key("agent_heading", lambda x: x[:, 0]), ("agent_heading",)),
        Damage("agent_valid 0.5", _map_key("agent_valid", lambda x: x * 0.5), ("agent_valid",)),
        Damage("agent_valid str", _map_key("agent_valid", lambda x: x.astype(str)), ("agent_valid",)),
        Damage("agent_valid one agent short", _map_key("agent_valid", lambda x: x[1:]), ("agent_valid",)),
        Damage("agent_size [N, 3]", _map_key("agent_size", lambda x: np.zeros((n, 3))), ("agent_size",)),
        Damage("agent_id str", _map_key("agent_id", lambda x: x.astype(str)), ("agent_id",)),
        Damage("agent_id float", _map_key("agent_id", lambda x: x.astype(float)), ("agent_id",)),
        Damage("agent_heading bool", _map_key("agent_heading", lambda x: x > 0), ("agent_heading",)),
        Damage("lane_vec bool", _map_key("lane_vec", lambda x: x > 0), ("lane_vec",)),
        Damage("lane_attr bytes", _map_key("lane_attr", lambda x: x.astype(bytes)), ("lane_attr",)),
        Damage("lane_start object", _map_key("lane_start", lambda x: x.astype(object)), ("lane_start",)),
        Damage("lane_start str", _map_key("lane_start", lambda x: x.astype(str)), ("lane_start",)),
        Damage("lane_start [L, 3]", _map_key("lane_start", lambda x: np.concatenate([x, x[:, :1]], 1)), ("lane_start",)),
        Damage("lane_vec one row short", _map_key("lane_vec", lambda x: x[1:]), ("lane_vec",)),
        Damage("lane_attr width 2", _map_key("lane_attr", lambda x: x[:, :2]), ("lane_attr",)),
        Damage("lane_attr str", _map_key("lane_attr", lambda x: x.astype(str)), ("lane_attr",)),
        Damage("NaN in lane_vec", _at_key("lane_vec", (3, 0), np.nan), ("lane_vec",)),
        Damage("inf in lane_start", _at_key("lane_start", (0, 1), -np.inf), ("lane_start",)),
        Damage("focal an array", _set_key("focal", np.array([0, 1])), ("focal",)),
        Damage("focal a 1-element array", _set_key("focal", np.array([0])), ("focal",)),
        Damage("focal a float", _set_key("focal", 1.0), ("focal",)),
        Damage("focal a string", _set_key("focal", "0"), ("focal",)),
        Damage("focal None", _set_key("focal", None), ("focal",)),
        Damage("focal True", _set_key("focal", True), ("focal",)),
        Damage("focal -1", _set_key("focal", -1), ("focal",)),
        Damage("focal = N", _set_key("focal", n), ("focal",)),
        Damage("focal huge", _set_key("focal", 10 ** 30), ("focal",)),
        Damage("ego a string", _set_key("ego", "me"), ("ego",)),
        Damage("level 'abc'", _set_key("level", "abc"), ("level",)),
        Damage("NaN position at a valid step", _at_key("agent_pos", (a1, s1, 1), np.nan), (f"agent_pos of agent {a1} (id {a1}) at step {s1}, a valid step, is not finite",)),
        Damage("inf position at a valid step", _at_key("agent_pos", (0, 19, 0), np.inf), ("agent_pos of agent 0 (id 0) at step 19, a valid step, is not finite",)),
        Damage("NaN heading at a valid step", _at_key("agent_heading", (a2, s2), np.nan), (f"agent_heading of agent {a2} (id {a2}) at step {s2}",)),
        Damage("huge position at a valid step", _at_key("agent_pos", (a3, s3, 0), 1e13), ("beyond",)),
        Damage("NaN position at an invalid step", _at_key("agent_pos", (bad_agent, bad_step, 0), np.nan), harmless=True),
        Damage("inf heading at an invalid step", _at_key("agent_heading", (bad_agent, bad_step), np.inf), harmless=True),
        Damage("huge position at an invalid step", _at_key("agent_pos", (bad_agent, bad_step, 1), 1e30), harmless=True),
        Damage("an extra key", _set_key("notes", object()), harmless=True),
        Damage("agent_valid as 0/1 ints", _map_key("agent_valid", lambda x: x.astype(np.int64)), harmless=True),
    ]
    d += [Damage(f"{key} missing", lambda s, k=key: {kk: v for kk, v in s.items() if kk != k}, (key,))
          for key in ("agent_pos", "agent_heading", "agent_valid", "lane_start", "lane_vec", "lane_attr", "focal")]
    return d


def _scene_with_invalid_steps() -> dict:
    scene = history_only(synthetic_scene(6, seed=SEED))
    scene["agent_valid"][4, :6] = False
    scene["agent_pos"][4, :6] = 0.0
    scene["agent_heading"][4, :6] = 0.0
    return scene


def test_damaged_samples_name_the_problem(tiny_model):
    scene = _scene_with_invalid_steps()
    predictors = (ConstantVelocityPredictor(), PioformerPredictor(model=tiny_model, stage=3))
    references = [p.predict(scene) for p in predictors]
    problems = []
    groups = combinations(sample_damages(scene), np.random.default_rng(SEED + 4), count=150)
    for group in groups:
        damaged, what, names, harmless = apply_all(group, scene)
        for predictor, ref in zip(predictors, references):
            result, error = outcome(lambda: predictor.predict(damaged))
            problem = judge(f"{predictor.name}: {what}", result, error, names, harmless,
                            lambda p: np.array_equal(p.traj, ref.traj, equal_nan=True)
                            and np.array_equal(p.probs, ref.probs, equal_nan=True))
            if problem:
                problems.append(problem)
    for not_a_sample in (None, [1, 2], np.zeros(3), "scene"):
        _, error = outcome(lambda: validate_sample(not_a_sample))
        if error is None or "mapping" not in str(error):
            problems.append(f"{type(not_a_sample).__name__} as the sample: {error}")
    assert len(groups) > 190
    assert not problems, "\n".join(problems)


# --------------------------------------------------------------------------- far from the origin
def test_predictions_do_not_depend_on_where_the_scene_lies(tiny_model):
    """A float64 scene shifted up to 1e7 m predicts the same relative positions to 1e-3 m, in float64."""
    rng = np.random.default_rng(SEED + 5)
    predictors = (ConstantVelocityPredictor(), PioformerPredictor(model=tiny_model, stage=3))
    shifts = [(FAR, 0.0), (0.0, -FAR), (FAR, FAR), (-FAR, FAR)] + [tuple(rng.uniform(-FAR, FAR, 2)) for _ in range(8)]
    worst = 0.0
    for i, shift in enumerate(shifts):
        seed = int(rng.integers(1000))
        near = history_only(synthetic_scene(7, seed=seed, dtype=np.float64))
        far = history_only(synthetic_scene(7, seed=seed, offset=shift, dtype=np.float64))
        for predictor in predictors:
            a, b = predictor.predict(near), predictor.predict(far)
            assert b.traj.dtype == np.float64, predictor.name
            ok = a.predicted
            assert ok.any() and (a.predicted == b.predicted).all()
            worst = max(worst, float(np.abs(b.traj[ok] - np.asarray(shift) - a.traj[ok]).max()))
            np.testing.assert_allclose(a.probs[ok], b.probs[ok], atol=1e-4)
    assert worst < SHIFT_TOLERANCE, worst


def test_float32_scene_keeps_float32_constant_velocity_output():
    scene = history_only(synthetic_scene(4, seed=1))
    assert ConstantVelocityPredictor().predict(scene).traj.dtype == np.float32
