"""sim/data/dataset.py: deterministic generation (any worker count), resume, manifest, bad input, the folder's lock."""
import json
import shutil
import socket
import subprocess
import sys

import numpy as np
import pytest

from predictor.sample import NO_LEVEL, TOTAL_STEPS, scored_rows, validate_sample
from predictor.shards import read_shard
from scenarios import get_scenario
from atomic_io.dir_lock import acquire, release
from sim import cli
from predictor.manifest import MANIFEST, manifest_sha256, read_manifest as load_manifest
from sim.data.dataset import DATASET_LOCK_FILE, DEFAULT_SPLITS, generate, plan_tasks, shard_paths

SCENES = ["roundabout", "intersection"]


def _tasks(seed=11, episodes=2, stride=10):
    return plan_tasks([get_scenario(n) for n in SCENES], {n: episodes for n in SCENES}, seed, stride)


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("w1")
    return out, generate(out, _tasks(), workers=1, progress=False)


def _shard_bytes(folder):
    return {p.name: p.read_bytes() for p in sorted((folder / "shards").glob("*.npz"))}


@pytest.mark.slow
def test_same_seed_same_bytes_with_any_worker_count(one_worker, tmp_path):
    out1, m1 = one_worker
    m2 = generate(tmp_path, _tasks(), workers=2, progress=False)
    assert _shard_bytes(out1) == _shard_bytes(tmp_path) and len(_shard_bytes(out1)) == 4
    assert m1["counts"] == m2["counts"] and m1["shards"] == m2["shards"]


def test_different_seed_differs(one_worker, tmp_path):
    out1, _ = one_worker
    generate(tmp_path, _tasks(seed=12, episodes=1), workers=1, progress=False)
    a = read_shard(out1 / "shards" / "roundabout-0000011.npz")
    b = read_shard(tmp_path / "shards" / "roundabout-0000012.npz")
    assert len(a) != len(b) or not np.array_equal(a.arrays["agent_pos"], b.arrays["agent_pos"])


def test_manifest_counts_and_samples(one_worker):
    out, m = one_worker
    disk = load_manifest(out)
    assert disk["counts"] == m["counts"] and disk["format_version"] == m["format_version"]
    c = m["counts"]
    assert c["episodes"] == 4 and set(c["per_scene"]) == set(SCENES)
    # samples are windows; the level and split counts count scored agents
    assert c["samples"] == c["windows"] == sum(s["windows"] for s in c["per_scene"].values())
    assert c["windows"] == sum(v["windows"] for v in c["per_split"].values())
    assert c["scored_agents"] == sum(c["per_level"].values()) == sum(v["scored_agents"] for v in c["per_split"].values())
    assert c["scored_agents"] > c["windows"] > 0
    assert set(m["scenarios"]) == set(SCENES) and m["scenarios"]["roundabout"]["env_id"] == "roundabout-generic-v1"
    for entry in m["shards"]:
        shard = read_shard(out / entry["path"])
        assert len(shard) == entry["samples"] == entry["windows"] and entry["split"] == DEFAULT_SPLITS.split_of(entry["seed"])
        scored, scored_at = 0, {}
        for s in shard:
            validate_sample(s, TOTAL_STEPS)
            assert s["level"] == s["agent_level"][s["focal"]] != NO_LEVEL  # centred on a scored candidate
            assert s["scene"] == entry["scene"] and s["seed"] == entry["seed"]
            scored += len(scored_rows(s))
            for vid in s["agent_id"][scored_rows(s)]:  # every vehicle of a step scored once
                assert (int(s["t0"]), int(vid)) not in scored_at
                scored_at[int(s["t0"]), int(vid)] = True
        assert scored == entry["scored_agents"] == sum(entry["levels"].values())
        assert shard.meta["settings"]["tow_crashed"]
        assert sum(shard.meta["agents"]) == sum(shard.meta["scored"]) == len(shard)
        assert sum(sum(h) for h in shard.meta["neighbours"].values()) == scored
        assert shard.meta["episode"]["speed_clamps"] >= shard.meta["episode"]["speed_clamped_vehicles"] >= 0
    for name, scene in c["per_scene"].items():
        assert sum(scene["agents"]) == scene["windows"] and sum(scene["splits"].values()) == scene["scored_agents"]
        assert scene["speed_clamps"] >= 0
    assert c["speed_clamps"] == sum(s["speed_clamps"] for s in c["per_scene"].values())
    assert shard_paths(out, split="train") == [out / e["path"] for e in m["shards"] if e["split"] == "train"]


def test_resume_skips_valid_shards_and_redoes_broken_ones(one_worker, tmp_path):
    out, _ = one_worker
    shutil.copytree(out, tmp_path / "d")
    d = tmp_path / "d"
    before = {p.name: p.stat().st_mtime_ns for p in (d / "shards").glob("*.npz")}
    m = generate(d, _tasks(), workers=1, progress=False)
    assert m["generation"]["episodes_generated_now"] == 0
    assert {p.name: p.stat().st_mtime_ns for p in (d / "shards").glob("*.npz")} == before
    # the same dataset, however its generation went: the same fingerprint
    assert load_manifest(d)["generation"] != load_manifest(out)["generation"]
    assert manifest_sha256(d) == manifest_sha256(out)
    broken = d / "shards" / "intersection-0000012.npz"
    data = broken.read_bytes()
    broken.write_bytes(data[:100])
    m = generate(d, _tasks(), workers=1, progress=False)
    assert m["generation"]["episodes_generated_now"] == 1 and broken.read_bytes() == data
    # other settings: regenerated
    m = generate(d, _tasks(stride=25), workers=1, progress=False)
    assert m["generation"]["episodes_generated_now"] == 4
    assert manifest_sha256(d) != manifest_sha256(out)


def _cli(args, capsys):
    code = cli.main(args)
    return code, capsys.readouterr()


def test_unknown_scenario(tmp_path, capsys):
    code, out = _cli(["generate", "--scenarios", "highway,nope", "--episodes", "1", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "unknown scenario 'nope'" in out.err and "roundabout" in out.err
    assert not (tmp_path / "x").exists()


def test_zero_episodes(tmp_path, capsys):
    code, out = _cli(["generate", "--scenarios", "highway", "--episodes", "0", "--out", str(tmp_path / "x")], capsys)
    assert code == 2 and "--episodes: must be an integer >= 1, got 0" in out.err
    assert not (tmp_path / "x").exists()


def test_unwritable_output(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, out = _cli(["generate", "--scenarios", "highway", "--episodes", "1", "--out", str(blocker / "sub")], capsys)
    assert code == 2 and "cannot be created" in out.err
    code, out = _cli(["generate", "--scenarios", "highway", "--episodes", "1", "--out", "/proc/pioformer-dataset"], capsys)
    assert code == 2 and "not writable" in out.err


def test_custom_dataset_needs_out(capsys):
    code, out = _cli(["generate", "--scenarios", "highway", "--episodes", "1"], capsys)
    assert code == 2 and "--out" in out.err


def test_cli_generate_and_stats(tmp_path, capsys):
    code, out = _cli(["generate", "--scenarios", "intersection", "--episodes", "1", "--seed", "3", "--out", str(tmp_path),
                      "--workers", "1", "--no-progress"], capsys)
    assert code == 0 and "windows with" in out.out and "scored agents from 1 episodes" in out.out
    m = json.loads((tmp_path / MANIFEST).read_text())
    assert m["settings"]["intersection"]["window_radius_m"] == 100.0
    assert m["settings"]["intersection"]["score_radius_m"] == 50.0
    code, out = _cli(["dataset-stats", str(tmp_path)], capsys)
    assert code == 0 and "intersection" in out.out and "strong" in out.out and "per window" in out.out
    code, out = _cli(["dataset-stats", "--json", str(tmp_path)], capsys)
    stats = json.loads(out.out)
    assert code == 0 and stats["windows"] == m["counts"]["windows"]
    assert stats["distributions"]["all"]["agents_per_window"]["n"] == m["counts"]["windows"]
    code, out = _cli(["dataset-stats", str(tmp_path / "nothing")], capsys)
    assert code == 2 and "manifest.json" in out.err


def _copy_of(one_worker, tmp_path):
    d = tmp_path / "copy"
    shutil.copytree(one_worker[0], d)
    return d


def test_a_held_dataset_folder_refuses_a_second_generation(one_worker, tmp_path, capsys):
    d = _copy_of(one_worker, tmp_path)
    manifest = (d / MANIFEST).read_bytes()
    holder = acquire(d, DATASET_LOCK_FILE, "pioformer generate")  # as another live generation would
    try:
        code, out = _cli(["generate", "--scenarios", ",".join(SCENES), "--episodes", "2", "--seed", "11",
                          "--stride", "10", "--workers", "1", "--no-progress",
                          "--out", str(d)], capsys)
        assert code == 2 and len(out.err.strip().splitlines()) == 1
        assert out.err.startswith("pioformer generate: error: ")
        for fact in (f"PID {holder.pid}", holder.host, holder.started, f"remove {d / DATASET_LOCK_FILE}"):
            assert fact in out.err
        assert (d / MANIFEST).read_bytes() == manifest
    finally:
        release(d, DATASET_LOCK_FILE, holder)
    assert not (d / DATASET_LOCK_FILE).exists()


def test_a_stale_dataset_lock_is_taken_over(one_worker, tmp_path, capsys):
    d = _copy_of(one_worker, tmp_path)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    (d / DATASET_LOCK_FILE).write_text(json.dumps({"host": socket.gethostname(), "pid": gone.pid,
                                                   "started": "2030-01-01T00:00:00+00:00",
                                                   "command": "pioformer generate"}))
    m = generate(d, _tasks(), workers=1, progress=False)
    assert m["generation"]["episodes_generated_now"] == 0  # the killed generation's shards are kept
    assert f"taking over the stale lock {d / DATASET_LOCK_FILE}" in capsys.readouterr().err
    assert not (d / DATASET_LOCK_FILE).exists()


@pytest.mark.slow
def test_bench_generate_reports_windows_and_scored_agents_per_second(tmp_path, capsys):
    out = tmp_path / "bench.json"
    code, _ = _cli(["bench", "generate", "--scenarios", "roundabout", "--episodes", "1", "--workers", "1",
                    "--json", str(out)], capsys)
    result = json.loads(out.read_text())
    run = result["runs"][0]
    assert code == 0 and run["windows"] > 0 and run["scored_agents"] >= run["windows"]
    assert run["windows_per_s"] > 0 and run["scored_agents_per_s"] > run["windows_per_s"]
    assert result["window_radius_m"] == 100.0 and result["identical_shards_across_worker_counts"]
