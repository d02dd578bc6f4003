"""The "ray" backend of sim/loop/runner.py on a real local Ray cluster of 2 workers: the same
episodes.jsonl as the local backend, and a sweep killed mid-run resumes with every episode exactly
once. Slow: starting a Ray cluster and its workers takes tens of seconds."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sim.evaluation.experiment import run_grid
from sim.loop.episode_log import load_episode_log
from sim.loop.run_dir import EPISODES_FILE, read_episodes
from sim.loop.runner import make_tasks

ray = pytest.importorskip("ray")

pytestmark = pytest.mark.slow

#: The repository under test: Ray's worker processes import it through PYTHONPATH (they do not
#: inherit the pytest process's sys.path).
REPO_ROOT = Path(__file__).resolve().parents[3]
#: Takeover at step 19 (sim.loop.episode.TAKEOVER_STEP), then a handful of policy steps.
MAX_STEPS = 24
#: A Ray cluster of this many one-CPU workers.
RAY_WORKERS = 2
#: Seeds past the default dataset's episode seeds (sim.cli.grid.CLOSED_LOOP_FIRST_SEED's rule).
FIRST_SEED = 1000
#: Per-run fields that differ between two runs of the same episode: where and how it ran, how long it took.
RUN_FIELDS = ("provenance", "wall_s")
TIMING_PREFIX = "time_"
#: How long the killed sweep may take to write its first line (Ray's start included).
FIRST_LINE_TIMEOUT_S = 300


def _ray_env() -> dict[str, str]:
    """The environment of a Ray driver and, through its raylet, of its workers."""
    path = os.pathsep.join(p for p in (str(REPO_ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=path, OMP_NUM_THREADS="1", RAY_USAGE_STATS_ENABLED="0")


def _comparable(row: dict) -> dict:
    """An episodes.jsonl line without its provenance and timing fields."""
    return {k: v for k, v in row.items() if k not in RUN_FIELDS and not k.startswith(TIMING_PREFIX)}


def _rows_by_key(out: Path) -> dict[str, dict]:
    rows = read_episodes(out)
    assert len(rows) == len({r["key"] for r in rows})
    return {r["key"]: _comparable(r) for r in rows}


def _keys(out: Path) -> list[str]:
    path = out / EPISODES_FILE
    if not path.is_file():
        return []
    keys = []
    for line in path.read_text().splitlines():
        try:
            keys.append(json.loads(line)["key"])
        except (json.JSONDecodeError, KeyError):  # a line being written
            pass
    return keys


def test_ray_cluster_writes_the_local_backends_episodes(tmp_path, monkeypatch):
    """2 scenes x 2 policies (rule-based and planner-based) x 2 seeds: every line equal to the
    local backend's apart from provenance and timing, and every log's states and controls equal."""
    for name, value in _ray_env().items():
        monkeypatch.setenv(name, value)
    tasks = make_tasks(["merge", "highway"], ["idm", "cv-planner"], 2, FIRST_SEED, max_steps=MAX_STEPS)
    assert run_grid(tasks, tmp_path / "local", workers=1, progress=False) == (len(tasks), 0)
    try:
        assert run_grid(tasks, tmp_path / "ray", workers=RAY_WORKERS, backend="ray", progress=False) == (len(tasks), 0)
        assert ray.cluster_resources().get("CPU") == RAY_WORKERS
    finally:
        ray.shutdown()
    local, remote = _rows_by_key(tmp_path / "local"), _rows_by_key(tmp_path / "ray")
    assert sorted(local) == sorted(t.key for t in tasks)
    assert not any(r.get("error") for r in local.values())
    assert remote == local
    assert {r["provenance"]["backend"] for r in read_episodes(tmp_path / "ray")} == {"ray"}
    for t in tasks:
        a, b = load_episode_log(tmp_path / "local" / t.log_rel), load_episode_log(tmp_path / "ray" / t.log_rel)
        np.testing.assert_array_equal(a["state"], b["state"])
        np.testing.assert_array_equal(a["ego_control"], b["ego_control"])


def test_ray_sweep_killed_mid_run_resumes_with_every_episode_once(tmp_path):
    out = tmp_path / "run"
    args = [sys.executable, "-m", "sim.cli", "run", "--scenario", "highway,merge", "--policy", "idm",
            "--episodes", "4", "--seed", str(FIRST_SEED), "--max-steps", str(MAX_STEPS),
            "--workers", str(RAY_WORKERS), "--backend", "ray", "--out", str(out), "--no-report"]
    expected = {t.key for t in make_tasks(["highway", "merge"], ["idm"], 4, FIRST_SEED)}
    env = _ray_env()
    proc = subprocess.Popen(args, env=env, cwd=REPO_ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.time() + FIRST_LINE_TIMEOUT_S
        while time.time() < deadline and proc.poll() is None and not _keys(out):
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the driver and the Ray processes it started
        proc.wait()
    first = _keys(out)
    assert 1 <= len(first) < len(expected), "the sweep should have been killed mid-way"
    with open(out / EPISODES_FILE, "a") as fh:  # a torn line, as a kill during a write leaves
        fh.write('{"key": "highway__idm__se')
    done = subprocess.run(args, env=env, cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    keys = _keys(out)
    assert sorted(keys) == sorted(expected) and len(keys) == len(set(keys))
    assert keys[:len(first)] == first  # the finished ones were kept, not re-run
    assert f"{len(expected) - len(first)} episodes run, {len(first)} already done" in done.stdout
    assert not any(r.get("error") for r in read_episodes(out))
    assert all((out / "logs" / f"{k}.npz").is_file() for k in keys)
