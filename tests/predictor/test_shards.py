"""predictor/shards.py: round trip, deterministic bytes, clear errors (no highway-env needed)."""
import json
import zipfile

import numpy as np
import pytest

from predictor.sample import AGENT_LEVEL_KEY, LANE_ATTR_DIM, NO_LEVEL, agent_levels, validate_sample
from predictor.shards import (FORMAT_VERSION, ShardError, check_shard, pack, read_meta, read_shard,
                              shard_bytes, unpack, write_shard)


def _sample(rng, n, lanes, t0=0, shared_lanes=None):
    valid = rng.random((n, 50)) > 0.2
    pos = np.where(valid[..., None], rng.normal(size=(n, 50, 2)) * 50, 0).astype(np.float32)
    lane_start = shared_lanes[0][:lanes] if shared_lanes is not None else rng.normal(size=(lanes, 2)).astype(np.float32)
    lane_vec = shared_lanes[1][:lanes] if shared_lanes is not None else rng.normal(size=(lanes, 2)).astype(np.float32)
    return {
        "agent_pos": pos, "agent_heading": np.where(valid, rng.normal(size=(n, 50)), 0).astype(np.float32),
        "agent_valid": valid, "agent_size": np.tile([5.0, 2.0], (n, 1)).astype(np.float32),
        "agent_type": np.zeros(n, np.int64), "agent_id": np.arange(n, dtype=np.int64) * 3,
        "focal": np.int64(n - 1), "ego": np.int64(0 if n > 1 else -1),
        "lane_start": lane_start, "lane_vec": lane_vec,
        "lane_attr": (np.zeros((lanes, LANE_ATTR_DIM), np.float32) if shared_lanes is not None
                      else rng.integers(0, 3, size=(lanes, LANE_ATTR_DIM)).astype(np.float32)),
        "level": np.int64(n % 3), "scene": "roundabout" if n % 2 else "highway", "seed": np.int64(7), "t0": np.int64(t0),
    }


def _samples(k=6, seed=0):
    rng = np.random.default_rng(seed)
    pool = (rng.normal(size=(40, 2)).astype(np.float32), rng.normal(size=(40, 2)).astype(np.float32))
    samples = [_sample(rng, n=1 + i, lanes=5 * i, t0=10 * i, shared_lanes=pool if i % 2 else None) for i in range(k)]
    for s in samples[::2]:  # windows with every agent labelled; the others carry their focal agent's label only
        s[AGENT_LEVEL_KEY] = rng.integers(NO_LEVEL, 3, size=len(s["agent_id"])).astype(np.int64)
    return samples


def _equal(a, b):
    """The same sample; one written without labels reads back with agent_levels of it."""
    assert set(a) | {AGENT_LEVEL_KEY} == set(b) | {AGENT_LEVEL_KEY}
    assert np.array_equal(agent_levels(a), agent_levels(b))
    for key in set(a) - {AGENT_LEVEL_KEY}:
        if key == "scene":
            assert a[key] == b[key]
        else:
            va, vb = np.asarray(a[key]), np.asarray(b[key])
            assert va.dtype == vb.dtype or key in ("focal", "ego", "level", "seed", "t0"), key
            assert np.array_equal(va, vb), key


def test_round_trip(tmp_path):
    samples = _samples()
    path = write_shard(tmp_path / "a.npz", samples, {"scene": "x", "seed": 7})
    shard = read_shard(path)
    assert len(shard) == len(samples) and shard.meta == {"scene": "x", "seed": 7}
    for s, r in zip(samples, unpack(shard)):
        _equal(s, r)
        validate_sample(r, 50)
    assert list(shard.level) == [int(s["level"]) for s in samples]
    assert list(shard.num_agents) == [len(s["agent_id"]) for s in samples]
    assert read_meta(path)["seed"] == 7
    # shared lane segments are stored once
    assert shard.arrays["lane_start"].shape[0] < sum(len(s["lane_start"]) for s in samples)
    _equal(shard[-1], samples[-1])
    with pytest.raises(IndexError):
        shard[len(samples)]


def test_unpack_packed_arrays_and_empty():
    samples = _samples(3)
    for s, r in zip(samples, unpack(pack(samples))):
        _equal(s, r)
    assert unpack(pack([])) == []


def test_empty_shard(tmp_path):
    path = write_shard(tmp_path / "e.npz", [], {"samples": 0})
    assert len(read_shard(path)) == 0 and check_shard(path)


def test_same_samples_same_bytes(tmp_path):
    a = write_shard(tmp_path / "a.npz", _samples(), {"k": 1}).read_bytes()
    b = write_shard(tmp_path / "b.npz", _samples(), {"k": 1}).read_bytes()
    assert a == b == shard_bytes(_samples(), {"k": 1})
    assert shard_bytes(_samples(seed=1), {"k": 1}) != a
    with zipfile.ZipFile(tmp_path / "a.npz") as z:
        assert {i.date_time for i in z.infolist()} == {(1980, 1, 1, 0, 0, 0)}
    # a plain numpy reader works too, without pickle
    with np.load(tmp_path / "a.npz", allow_pickle=False) as z:
        assert int(z["format_version"]) == FORMAT_VERSION


def test_truncated_shard_is_named(tmp_path):
    path = write_shard(tmp_path / "t.npz", _samples(), {})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShardError, match=r"t\.npz.*truncated or corrupted"):
        read_shard(path)
    assert not check_shard(path)


def test_corrupted_payload_is_caught(tmp_path):
    path = write_shard(tmp_path / "c.npz", _samples(), {})
    data = bytearray(path.read_bytes())
    mid = len(data) // 3
    data[mid:mid + 16] = bytes(16)
    path.write_bytes(bytes(data))
    with pytest.raises(ShardError, match=r"c\.npz"):
        read_shard(path)


def _rewrite(path, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    np.savez_compressed(path, **arrays)


def test_other_format_version_is_named(tmp_path):
    path = write_shard(tmp_path / "v.npz", _samples(), {})
    _rewrite(path, format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(ShardError, match=rf"v\.npz has format version {FORMAT_VERSION + 1}, this reader needs version {FORMAT_VERSION}"):
        read_shard(path)
    with pytest.raises(ShardError, match="format version"):
        read_meta(path)


def test_inconsistent_offsets_are_rejected(tmp_path):
    path = write_shard(tmp_path / "o.npz", _samples(), {})
    with np.load(path, allow_pickle=False) as z:
        offsets = z["agent_offsets"].copy()
    offsets[-1] += 3
    _rewrite(path, agent_offsets=offsets)
    with pytest.raises(ShardError, match="rows, offsets say"):
        read_shard(path)


def test_missing_file():
    with pytest.raises(FileNotFoundError):
        read_shard("/nonexistent/x.npz")


def test_meta_is_json(tmp_path):
    path = write_shard(tmp_path / "m.npz", _samples(1), {"a": [1, 2], "b": {"c": "d"}})
    with np.load(path, allow_pickle=False) as z:
        assert json.loads(str(z["meta"])) == {"a": [1, 2], "b": {"c": "d"}}


def test_labels_outside_the_levels_and_version_1_shards_are_refused(tmp_path):
    samples = _samples(2)
    samples[0][AGENT_LEVEL_KEY] = np.array([3], np.int64)
    with pytest.raises(ShardError, match=r"agent_level of row 0 is 3, expected one of \(-1, 0, 1, 2\)"):
        read_shard(write_shard(tmp_path / "bad.npz", samples))
    old = tmp_path / "v1.npz"
    with zipfile.ZipFile(write_shard(tmp_path / "v2.npz", _samples(2))) as src, zipfile.ZipFile(old, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "format_version.npy":
                buf = __import__("io").BytesIO()
                np.lib.format.write_array(buf, np.array(1, np.int64))
                data = buf.getvalue()
            dst.writestr(info, data)
    with pytest.raises(ShardError, match=r"format version 1 \(one sample per focal agent.*re-generate the dataset"):
        read_shard(old)
