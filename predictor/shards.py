"""The on-disk dataset shard: many samples (predictor/sample.py) in one compressed `.npz`.

No highway-env import here: the predictor reads shards with numpy alone.

Layout (FORMAT_VERSION 2), S samples, sum N agents, sum L lane segments, U unique segments:

| array            | shape              | meaning                                                   |
|------------------|--------------------|-----------------------------------------------------------|
| `format_version` | [] int64           | FORMAT_VERSION                                            |
| `meta`           | [] unicode         | JSON: generation settings, scenario, episode seed, split  |
| `agent_offsets`  | [S + 1] int64      | sample i's agents are rows agent_offsets[i]:[i+1]          |
| `agent_pos`      | [sum N, T, 2] f32  | concatenated per sample; likewise `agent_heading`, `agent_valid`, `agent_size`, `agent_type`, `agent_id`, `agent_level` |
| `lane_offsets`   | [S + 1] int64      | sample i's lane segments are `lane_index[lane_offsets[i]:[i+1]]` |
| `lane_index`     | [sum L] int32      | rows of the unique segment pool (samples of one episode share lanes) |
| `lane_start`, `lane_vec`, `lane_attr` | [U, 2], [U, 2], [U, A] f32 | the segment pool          |
| `focal`, `ego`, `level`, `seed`, `t0` | [S] int64 | per-sample scalars                         |
| `scene`          | [S] unicode        | per-sample scenario name                                  |

Writing is deterministic: entries in a fixed order, zip timestamps fixed to 1980-01-01, so the
same samples give identical bytes; the file is written to a temporary name and `os.replace`d.
Reading reads every member whole (so its zip CRC-32 is checked), parses it with pickles refused,
and validates the version, the dtype and shape of every array, the offsets and indices, and
finite values at valid steps (NaN at invalid steps is allowed; writers store 0 there). A truncated,
corrupted or inconsistent file, or one of another format version, raises `ShardError`
(predictor/errors.py, importable from here too) naming the file and what is wrong.

Version 2 stores every agent's label (`agent_level`): a sample is a scene window with all its
agents scored. Version 1 shards (one sample per focal agent, only that agent labelled) are refused
with the command that regenerates them.

API for the predictor's data reader::

    shard = read_shard(path)        # Shard: arrays loaded and validated
    len(shard); shard[i]            # one sample dict (predictor/sample.py keys), lazily sliced
    samples = unpack(shard)         # list of sample dicts
    shard.level, shard.scene        # per-sample arrays, for filtering without unpacking
    read_meta(path)                 # just the JSON metadata
"""
from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from atomic_io import write_bytes_atomic

from .errors import ShardError
from .sample import (AGENT_KEYS, AGENT_LEVEL_KEY, HISTORY_STEPS, LANE_ATTR_DIM, LANE_KEYS, LEVEL_VALUES, SCALAR_KEYS,
                     TOTAL_STEPS, agent_levels, describe_value, first_bad_lane, first_bad_step)

#: Bump when the layout changes; readers reject other versions.
FORMAT_VERSION = 2
#: What each older version held, for the message that refuses it.
OLDER_VERSIONS = {1: "one sample per focal agent, only that agent labelled"}
#: The per-agent arrays of a shard: the sample's agent arrays and every agent's label.
SHARD_AGENT_KEYS = AGENT_KEYS + (AGENT_LEVEL_KEY,)
SHARD_SUFFIX = ".npz"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
_AGENT_DTYPES = {
    "agent_pos": np.float32, "agent_heading": np.float32, "agent_valid": np.bool_,
    "agent_size": np.float32, "agent_type": np.int64, "agent_id": np.int64, AGENT_LEVEL_KEY: np.int64,
}
_REQUIRED = ("format_version", "meta", "agent_offsets", "lane_offsets", "lane_index", "scene") + SHARD_AGENT_KEYS + LANE_KEYS + SCALAR_KEYS


# --------------------------------------------------------------------------- pack / unpack
def pack(samples: Sequence[Mapping[str, Any]], steps: int | None = None) -> dict[str, np.ndarray]:
    """Samples -> the shard's ragged arrays (without `format_version` / `meta`).

    Lane segments are de-duplicated across samples (exact byte equality of start, vector and
    attributes), which shrinks a shard of one episode many times over. A sample without
    `agent_level` is stored with its focal agent labelled `level` (predictor.sample.agent_levels).
    """
    if steps is None:
        steps = int(np.asarray(samples[0]["agent_pos"]).shape[1]) if samples else 50
    out: dict[str, np.ndarray] = {}
    counts = np.array([np.asarray(s["agent_pos"]).shape[0] for s in samples], np.int64)
    out["agent_offsets"] = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    for key, dtype in _AGENT_DTYPES.items():
        parts = [np.asarray(agent_levels(s) if key == AGENT_LEVEL_KEY else s[key], dtype=dtype) for s in samples]
        if parts:
            out[key] = np.ascontiguousarray(np.concatenate(parts, axis=0))
        else:
            shape = {"agent_pos": (0, steps, 2), "agent_heading": (0, steps), "agent_valid": (0, steps),
                     "agent_size": (0, 2)}.get(key, (0,))
            out[key] = np.zeros(shape, dtype)
        for s, part in zip(samples, parts):
            if part.shape[0] != np.asarray(s["agent_pos"]).shape[0]:
                raise ValueError(f"{key} has {part.shape[0]} rows, agent_pos {np.asarray(s['agent_pos']).shape[0]}")
    # Lane pool.
    rows = []
    for s in samples:
        rows.append(np.concatenate([
            np.asarray(s["lane_start"], np.float32).reshape(-1, 2),
            np.asarray(s["lane_vec"], np.float32).reshape(-1, 2),
            np.asarray(s["lane_attr"], np.float32).reshape(-1, LANE_ATTR_DIM),
        ], axis=1))
    width = 4 + LANE_ATTR_DIM
    all_rows = np.concatenate(rows, axis=0) if rows else np.zeros((0, width), np.float32)
    lane_counts = np.array([r.shape[0] for r in rows], np.int64)
    out["lane_offsets"] = np.concatenate([[0], np.cumsum(lane_counts)]).astype(np.int64)
    if all_rows.shape[0]:
        view = np.ascontiguousarray(all_rows).view(np.dtype((np.void, all_rows.dtype.itemsize * width))).ravel()
        _, first, inverse = np.unique(view, return_index=True, return_inverse=True)
        # Pool in order of first appearance (deterministic and compresses well).
        order = np.argsort(first, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        pool = all_rows[first[order]]
        out["lane_index"] = rank[inverse.ravel()].astype(np.int32)
    else:
        pool = all_rows
        out["lane_index"] = np.zeros(0, np.int32)
    out["lane_start"] = np.ascontiguousarray(pool[:, 0:2])
    out["lane_vec"] = np.ascontiguousarray(pool[:, 2:4])
    out["lane_attr"] = np.ascontiguousarray(pool[:, 4:])
    for key in SCALAR_KEYS:
        out[key] = np.array([int(s[key]) for s in samples], np.int64)
    out["scene"] = np.array([str(s["scene"]) for s in samples], dtype=np.str_) if samples else np.zeros(0, "<U1")
    return out


@dataclass
class Shard:
    """A loaded, validated shard; `shard[i]` is sample i as a dict (arrays are views)."""

    path: Path
    arrays: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.arrays["agent_offsets"].shape[0] - 1)

    @property
    def level(self) -> np.ndarray:
        return self.arrays["level"]

    @property
    def scene(self) -> np.ndarray:
        return self.arrays["scene"]

    @property
    def num_agents(self) -> np.ndarray:
        """[S] agents per sample."""
        return np.diff(self.arrays["agent_offsets"])

    @property
    def num_lanes(self) -> np.ndarray:
        """[S] lane segments per sample."""
        return np.diff(self.arrays["lane_offsets"])

    def __getitem__(self, i: int) -> dict[str, Any]:
        n = len(self)
        if i < 0:
            i += n
        if not 0 <= i < n:
            raise IndexError(f"sample {i} out of range for {n} samples in {self.path}")
        a = self.arrays
        s0, s1 = int(a["agent_offsets"][i]), int(a["agent_offsets"][i + 1])
        l0, l1 = int(a["lane_offsets"][i]), int(a["lane_offsets"][i + 1])
        lanes = a["lane_index"][l0:l1]
        out: dict[str, Any] = {key: a[key][s0:s1] for key in SHARD_AGENT_KEYS}
        out["lane_start"] = a["lane_start"][lanes]
        out["lane_vec"] = a["lane_vec"][lanes]
        out["lane_attr"] = a["lane_attr"][lanes]
        for key in SCALAR_KEYS:
            out[key] = np.int64(a[key][i])
        out["scene"] = str(a["scene"][i])
        return out

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for i in range(len(self)):
            yield self[i]


def unpack(shard: "Shard | Mapping[str, np.ndarray]") -> list[dict[str, Any]]:
    """All samples of a shard (or of `pack`'s arrays) as a list of sample dicts."""
    if not isinstance(shard, Shard):
        shard = Shard(Path("<memory>"), dict(shard))
        _validate(shard.path, shard.arrays)
    return list(shard)


# --------------------------------------------------------------------------- write / read
def shard_bytes(samples: Sequence[Mapping[str, Any]], meta: Mapping[str, Any] | None = None) -> bytes:
    """The exact bytes `write_shard` writes (deterministic for the same samples and meta)."""
    arrays = pack(samples)
    entries: list[tuple[str, np.ndarray]] = [
        ("format_version", np.array(FORMAT_VERSION, np.int64)),
        ("meta", np.array(json.dumps(dict(meta or {}), sort_keys=True), dtype=np.str_)),
    ]
    entries += sorted(arrays.items())
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=6) as zf:
        for name, arr in entries:
            info = zipfile.ZipInfo(name + ".npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            payload = io.BytesIO()
            arr = np.asarray(arr)  # (np.ascontiguousarray would turn 0-d scalars into [1])
            np.lib.format.write_array(payload, arr if arr.flags.c_contiguous else arr.copy(), allow_pickle=False)
            zf.writestr(info, payload.getvalue(), compress_type=zipfile.ZIP_DEFLATED, compresslevel=6)
    return buf.getvalue()


def write_shard(path: str | os.PathLike, samples: Sequence[Mapping[str, Any]], meta: Mapping[str, Any] | None = None) -> Path:
    """Write samples to `path` atomically (temporary file in the same folder, then os.replace)."""
    return write_bytes_atomic(path, shard_bytes(samples, meta), make_parents=False)


#: What each stored array must be: (dtype kinds, shape with names for the dimensions). S samples,
#: A = sum N agents, T steps, L = sum L lane references, U pooled segments; 0-d entries are ().
_SCHEMA: dict[str, tuple[str, tuple[str, ...]]] = {
    "format_version": ("iu", ()), "meta": ("U", ()),
    "agent_offsets": ("iu", ("S+1",)), "lane_offsets": ("iu", ("S+1",)), "lane_index": ("iu", ("L",)),
    "agent_pos": ("f", ("A", "T", "2")), "agent_heading": ("f", ("A", "T")), "agent_valid": ("b", ("A", "T")),
    "agent_size": ("f", ("A", "2")), "agent_type": ("iu", ("A",)), "agent_id": ("iu", ("A",)),
    AGENT_LEVEL_KEY: ("iu", ("A",)),
    "lane_start": ("f", ("U", "2")), "lane_vec": ("f", ("U", "2")), "lane_attr": ("f", ("U", str(LANE_ATTR_DIM))),
    **{key: ("iu", ("S",)) for key in SCALAR_KEYS}, "scene": ("U", ("S",)),
}
_KIND_NAMES = {"iu": "an integer", "f": "a float", "b": "a bool", "U": "a unicode string"}


def _corrupted(path: Path, detail: str) -> ShardError:
    return ShardError(f"shard {path} is truncated or corrupted ({detail}); delete it and re-generate")


def _read_members(path: Path, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The shard's `.npy` members (all, or those of `names` present), each read whole so that its
    zip CRC is checked, parsed with pickles refused; ShardError for any damage."""
    if not path.exists():
        raise FileNotFoundError(f"shard {path} does not exist")
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                key = info.filename[:-len(".npy")] if info.filename.endswith(".npy") else None
                if key is None:
                    raise _corrupted(path, f"member {info.filename!r} is not a .npy array")
                if names is not None and key not in names:
                    continue
                try:
                    raw = zf.read(info)  # reading a member to its end checks its CRC-32
                    buf = io.BytesIO(raw)
                    out[key] = np.lib.format.read_array(buf, allow_pickle=False)
                except Exception as exc:  # noqa: BLE001 - a member that does not decode is damage
                    raise _corrupted(path, f"member {info.filename!r}: {type(exc).__name__}: {str(exc)[:200]}") from None
                if buf.tell() != len(raw):
                    raise _corrupted(path, f"member {info.filename!r} holds {len(raw) - buf.tell()} bytes "
                                           "beyond its array")
    except ShardError:
        raise
    except Exception as exc:  # noqa: BLE001 - the archive itself does not decode: damage to the file
        raise _corrupted(path, f"{type(exc).__name__}: {str(exc)[:200]}") from None
    return out


def _version_of(path: Path, arrays: Mapping[str, np.ndarray]) -> None:
    if "format_version" not in arrays:
        raise ShardError(f"shard {path} has no format_version: not a pioformer shard (this reader needs version {FORMAT_VERSION})")
    _check_schema(path, arrays, ("format_version",))
    version = int(arrays["format_version"])
    if version != FORMAT_VERSION:
        held = f" ({OLDER_VERSIONS[version]})" if version in OLDER_VERSIONS else ""
        raise ShardError(
            f"shard {path} has format version {version}{held}, this reader needs version {FORMAT_VERSION} "
            "(scene windows, every agent labelled); re-generate the dataset with this code: "
            "`pioformer generate` with the folder's scenarios and --out (it replaces shards of another version)"
        )


def _meta_of(path: Path, arrays: Mapping[str, np.ndarray]) -> dict:
    if "meta" not in arrays:
        return {}
    _check_schema(path, arrays, ("meta",))
    try:
        meta = json.loads(str(arrays["meta"]))
    except ValueError as exc:
        raise ShardError(f"shard {path}: meta is not valid JSON ({exc}); delete the shard and re-generate") from None
    if not isinstance(meta, dict):
        raise ShardError(f"shard {path}: meta is a JSON {type(meta).__name__}, expected an object")
    return meta


def _check_schema(path: Path, a: Mapping[str, np.ndarray], keys: Sequence[str]) -> None:
    """dtype kind and number of dimensions of each of `keys` (and the fixed widths) per _SCHEMA."""
    for key in keys:
        kinds, dims = _SCHEMA[key]
        arr = a[key]
        if arr.dtype.kind not in kinds:
            raise ShardError(f"shard {path}: {key} has dtype {arr.dtype}, expected {_KIND_NAMES[kinds]} array")
        if arr.ndim != len(dims) or any(d.isdigit() and arr.shape[i] != int(d) for i, d in enumerate(dims)):
            raise ShardError(f"shard {path}: {key} has shape {arr.shape}, expected [{', '.join(dims)}]")


def _validate(path: Path, a: Mapping[str, np.ndarray]) -> None:
    missing = [k for k in _REQUIRED if k not in a and k not in ("format_version", "meta")]
    if missing:
        raise ShardError(f"shard {path} is missing arrays {', '.join(missing)}")
    _check_schema(path, a, [k for k in _SCHEMA if k in a])
    ao, lo = a["agent_offsets"], a["lane_offsets"]
    s = ao.shape[0] - 1
    if s < 0 or ao[0] != 0 or np.any(ao[1:] < ao[:-1]):
        raise ShardError(f"shard {path}: agent_offsets are not a non-decreasing sequence from 0")
    if lo.shape != ao.shape or lo[0] != 0 or np.any(lo[1:] < lo[:-1]):
        raise ShardError(f"shard {path}: lane_offsets are inconsistent with agent_offsets")
    total_agents, total_lanes = int(ao[-1]), int(lo[-1])
    for key in SHARD_AGENT_KEYS:
        if a[key].shape[0] != total_agents:
            raise ShardError(f"shard {path}: {key} has {a[key].shape[0]} rows, offsets say {total_agents}")
    steps = a["agent_pos"].shape[1]
    if steps not in (HISTORY_STEPS, TOTAL_STEPS):
        raise ShardError(f"shard {path}: agent_pos has {steps} steps, expected {HISTORY_STEPS} or {TOTAL_STEPS}")
    for key in ("agent_heading", "agent_valid"):
        if a[key].shape[1] != steps:
            raise ShardError(f"shard {path}: {key} has {a[key].shape[1]} steps, agent_pos {steps}")
    if a["lane_index"].shape[0] != total_lanes:
        raise ShardError(f"shard {path}: lane_index has {a['lane_index'].shape[0]} rows, offsets say {total_lanes}")
    pool = a["lane_start"].shape[0]
    for key in ("lane_vec", "lane_attr"):
        if a[key].shape[0] != pool:
            raise ShardError(f"shard {path}: {key} has {a[key].shape[0]} rows, lane_start {pool} (the lane pool)")
    if total_lanes and (a["lane_index"].min() < 0 or a["lane_index"].max() >= pool):
        raise ShardError(f"shard {path}: lane_index points outside the lane pool of {pool}")
    for key in SCALAR_KEYS + ("scene",):
        if a[key].shape != (s,):
            raise ShardError(f"shard {path}: {key} has shape {a[key].shape}, expected ({s},)")
    focal_n = np.diff(ao)
    if s and (np.any(a["focal"] < 0) or np.any(a["focal"] >= focal_n)):
        bad = int(np.flatnonzero((a["focal"] < 0) | (a["focal"] >= focal_n))[0])
        raise ShardError(f"shard {path}: sample {bad} has focal index {int(a['focal'][bad])}, "
                         f"expected 0 <= focal < {int(focal_n[bad])} (its agents)")
    if total_agents and not np.isin(a[AGENT_LEVEL_KEY], LEVEL_VALUES).all():
        row = int(np.flatnonzero(~np.isin(a[AGENT_LEVEL_KEY], LEVEL_VALUES))[0])
        raise ShardError(f"shard {path}: {AGENT_LEVEL_KEY} of row {row} is {int(a[AGENT_LEVEL_KEY][row])}, expected one "
                         f"of {LEVEL_VALUES}; delete the shard and re-generate it")
    _check_finite(path, a)


def _check_finite(path: Path, a: Mapping[str, np.ndarray]) -> None:
    """Positions / headings finite at valid steps and the lane pool finite, for the whole shard at
    once (vectorised); the error names the sample, its agent and the step."""
    found = first_bad_step(a["agent_pos"], a["agent_heading"], a["agent_valid"])
    if found is not None:
        key, row, step = found
        sample = int(np.searchsorted(a["agent_offsets"], row, side="right") - 1)
        raise ShardError(
            f"shard {path}: sample {sample}: {key} of agent {row - int(a['agent_offsets'][sample])} "
            f"(id {int(a['agent_id'][row])}) at step {step}, a valid step, {describe_value(a[key][row, step])}; "
            "delete the shard and re-generate it")
    lane = first_bad_lane(a)
    if lane is not None:
        key, segment = lane
        raise ShardError(f"shard {path}: {key} {describe_value(a[key][segment])} at pooled lane segment {segment}; "
                         "delete the shard and re-generate it")


def read_meta(path: str | os.PathLike) -> dict:
    """The shard's metadata (JSON) after checking its version; cheap (reads two small entries)."""
    path = Path(path)
    arrays = _read_members(path, ("format_version", "meta"))
    _version_of(path, arrays)
    return _meta_of(path, arrays)


def read_shard(path: str | os.PathLike) -> Shard:
    """Load and validate a shard (see the module docstring); ShardError on any problem."""
    path = Path(path)
    arrays = _read_members(path)
    _version_of(path, arrays)
    meta = _meta_of(path, arrays)
    _validate(path, arrays)
    arrays.pop("meta", None)
    arrays.pop("format_version", None)
    return Shard(path, arrays, meta)


def check_shard(path: str | os.PathLike) -> bool:
    """True when the shard reads and validates; False for any ShardError (used by resume)."""
    try:
        read_shard(path)
    except ShardError:
        return False
    return True
